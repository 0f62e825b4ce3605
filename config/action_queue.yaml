action_queue:
  ros__parameters:
    rule: paper
    min_repeats: 2
    # Only the newest change of prediction waits (symbol_predictor/action_queue.py): with the
    # paper's unbounded queue, 10-16 stale symbols piled up behind one long primitive and ran
    # afterwards, out of date (ablation row no_one_slot_queue: max_length 16).
    max_length: 1
    retry_failed: true
    recover_home: true      # a failed approach is retried from home (`#` first)
    max_retries: 3          # ... at most 3 times per symbol since it last succeeded
    drop_done_pending: true # an action reported done drops its copies still pending
    home_after_failures: 2  # an action that failed twice is retried from home
    requeue_standing: 6     # idle, nothing pending: the last symbol pushed, predicted 6 times
                            # in a row (3 s), is queued again
