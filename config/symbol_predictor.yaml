symbol_predictor:
  ros__parameters:
    model_path: ""          # empty: models/<task>/seq2seq_sl20.pt
    publish_hz: 2.0
    flicker_min_len: 0
    flicker_threshold: 0.5
    flicker_feed_decoder: false
    flicker_start_threshold: -1.0     # < 0: the same as flicker_threshold
    flicker_return_window: 0          # frames a switch back to the symbol just left is refused
    threads: 1
    # Models that read the joint state too (<kind>_joints_sl<SL>.pt): the largest gap between
    # a camera frame's stamp and the /joint_states sample paired with it.
    joint_tolerance_s: 0.05
    # Closed-loop masking rules (symbol_predictor/masking.py; each one an ablation row,
    # docs/evaluation.md). run_episode adds mask_all_done for BLOCKS.
    mask_completed: true
    mask_through_approach: true
    approach_grammar: true
    approach_first: true
    mask_dead_approach: true
    no_done_after_recovery: true
    idle_no_action_s: 2.0   # `_` masked after 2 s sim at rest with work left (0: off)
