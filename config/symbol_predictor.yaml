symbol_predictor:
  ros__parameters:
    model_path: ""          # empty: models/<task>/seq2seq_sl20.pt
    publish_hz: 2.0
    flicker_min_len: 0
    flicker_threshold: 0.5
    threads: 1
