"""Frame embeddings, seq2seq symbol prediction, action queue."""
