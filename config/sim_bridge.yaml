sim_bridge:
  ros__parameters:
    clock_steps: 12         # 20 Hz sim clock: one /clock per control tick (docs/interfaces.md)
    joint_state_steps: 4    # 60 Hz /joint_states
    goal_period_s: 1.0
    # Sim time waits for the slowest starters (torch / pinocchio imports take seconds).
    start_after: [/dsp_controller/state, /symbol_predictor/symbol_stamped, /perception/object_poses]
    lockstep: true          # sim time waits for each 20 Hz controller tick (see SimBridgeConfig)
    # The arm driver's velocity cap (rad/s, panda_joint1..7): the Panda datasheet's limits
    # (contract.ARM_VELOCITY_LIMITS). Targets outside the URDF's joint range are refused.
    arm.max_joint_velocity: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
