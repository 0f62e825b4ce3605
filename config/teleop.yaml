teleop:
  ros__parameters:
    rate_hz: 20.0
    deadman_s: 0.5            # no twist this long: hold where the arm was commanded last
    max_linear_speed: 0.25    # m/s of the tool point; faster twists are scaled down to it
    max_angular_speed: 1.0    # rad/s; a twist over 10 x a cap is refused (refuse_factor)
    # The tool point's box (m, panda_link0): above the table top (z = 0), around the cabinet
    # (front x = 0.60) and the open door's handle (y = 0.53); sil_common/scene_layout.py.
    x_min: 0.10
    x_max: 0.80
    y_min: -0.60
    y_max: 0.60
    z_min: 0.0
    z_max: 0.70
    max_reach: 0.85           # m from the shoulder (0, 0, 0.333)
    # How far the target may lead the measured tool pose: an arm held back by contact does not
    # wind up, and once free it moves on from where it is.
    tether_m: 0.04
    tether_rad: 0.3
    # The driver's cap (contract.ARM_VELOCITY_LIMITS); the per-tick joint step stays within it.
    joint_velocity_cap: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
    urdf_path: ""             # empty: the simulated Panda's URDF
