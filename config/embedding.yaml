embedding:
  ros__parameters:
    model_path: models/embedding_manip.pt
    threads: 1
