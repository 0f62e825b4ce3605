action_queue:
  ros__parameters:
    rule: paper
    min_repeats: 2
    max_length: 16
