dsp_controller:
  ros__parameters:
    primitives_dir: models/primitives
    primitives: learned
    max_input_age_s: 1.0
    # '#' returns to the simulated world's rest pose (sil_common.scene_layout.HOME_Q), where the
    # demonstrations start and end.
    controller.home_q: [1.0, -1.0, 0.0, -2.7, 0.0, 1.75, 0.785]
    # The arm hides what it works on (the cup under the hand carrying the ball): a static
    # object's last sighting stays the target this long (the 3 s core default failed task C).
    controller.max_pose_age_s: 30.0
    # Perception sees a held cup partly hidden by the hand, 5-9 cm off its grasp point while it
    # is firmly held (false "grasp lost" on D in closed loop); a dropped object lands farther.
    controller.lost_distance: 0.15
    # The cabinet opening's plane (x, panda_link0; sil_common.scene_layout.CAB_FRONT). Unset, the
    # controller skips every "enter" phase (come level in front of the opening first) and
    # reaches for an object inside straight through the cabinet's side/roof: the closed loop's
    # H/G/B reach stalls (failed_no_progress 0.19 m short) came from this.
    controller.cabinet_front_x: 0.60
