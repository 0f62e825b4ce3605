symbol_predictor:
  ros__parameters:
    model_path: ""          # empty: models/<task>/seq2seq_sl20.pt
    publish_hz: 2.0
    # The causal flicker filter (symbol_predictor/postprocess.py FlickerConfig); min_len 0: off.
    # flicker.start_threshold (the first switch's own threshold) stays unset: flicker.threshold.
    flicker.min_len: 0
    flicker.threshold: 0.5
    flicker.feed_decoder: false
    flicker.return_window: 0          # frames a switch back to the symbol just left is refused
    threads: 1
    # Models that read the joint state too (<kind>_joints_sl<SL>.pt): the largest gap between
    # a camera frame's stamp and the /joint_states sample paired with it.
    joint_tolerance_s: 0.05
    # Closed-loop masking rules (symbol_predictor/masking.py; each one an ablation row,
    # docs/evaluation.md). run_episode adds mask.mask_all_done for BLOCKS.
    mask.mask_completed: true
    mask.mask_through_approach: true
    mask.approach_grammar: true
    mask.approach_first: true
    mask.mask_dead_approach: true
    mask.no_done_after_recovery: true
    mask.idle_no_action_s: 2.0   # `_` masked after 2 s sim at rest with work left (0: off)
