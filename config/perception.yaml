perception:
  ros__parameters:
    objects: [cup, ball, handle]
    # The head camera's optical frame in panda_link0 (the hand-eye calibration).
    camera_position: [0.1, -0.55, 0.85]
    camera_quat: [0.8662895827011374, -0.32315488453267605, 0.13314044917966888, -0.35691301503083067]
    smoothing: true
