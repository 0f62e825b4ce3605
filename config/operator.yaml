operator:
  ros__parameters:
    rate_hz: 20.0
    # The teleop node's caps (config/teleop.yaml): a twist above them would only be scaled down.
    max_linear_speed: 0.25
    max_angular_speed: 1.0
    travel_speed: [0.18, 0.25]
    pos_gain: 4.0
    rot_gain: 3.0
    waypoint_timeout_s: 10.0
    grasp_retries: 2
