# Recording a teleoperated episode (scripts/record.py, `make record`): the simulator, perception,
# the teleop node and the scripted operator at its device, recorded to one MCAP. Start with
#   .venv/bin/sil-launch launch/record.yaml --task C --seed 3 mcap:=rec.mcap operator_labels:=rec.operator.json
# No controller runs, so nothing announces control ticks: the simulator runs free at --rtf
# (lockstep off) and every node follows its /clock. The MCAP holds what training needs and no
# simulator truth (/sim/goal_status is read by scripts/record.py, never recorded).
arguments:
  mcap: recording.mcap
  operator_labels: ""         # the operator's own per-frame labels (scoring the labeller only)
global_parameters:
  use_sim_time: true
nodes:
  - name: recorder
    module: sil_tools.recorder_node
    overrides:
      output: "$(arg mcap)"
      discovery_period_s: 0.5
      run_info: '{"task": "$(arg task)", "source": "scripted operator (sim_bridge.operator_node)"}'
      topics: [/camera/color/image_raw, /camera/depth/image_raw, /camera/color/camera_info,
               /joint_states, /arm_controller/joint_trajectory, /gripper_controller/command,
               /teleop/twist, /teleop/gripper, /teleop/state, /perception/object_poses, /clock]
  - name: sim_bridge
    module: sim_bridge.sim_bridge_node
    parameters: [../config/sim_bridge.yaml]
    # Sim time starts once the operator, the teleop node and perception are up.
    overrides: {use_sim_time: false, task: "$(arg task)", scenario: "$(arg scenario)",
                seed: "$(arg seed)", rtf: "$(arg rtf)", lockstep: false,
                start_after: [/teleop/twist, /arm_controller/joint_trajectory,
                              /perception/object_poses, /teleop/state]}
    required: true
  - name: perception
    module: perception.perception_node
    parameters: [../config/perception.yaml]
    respawn: true
    respawn_delay: 0.5
  - name: teleop
    module: teleop.teleop_node
    parameters: [../config/teleop.yaml]
    required: true
  - name: operator
    module: sim_bridge.operator_node
    parameters: [../config/operator.yaml]
    overrides: {task: "$(arg task)", scenario: "$(arg scenario)", seed: "$(arg seed)",
                operator_labels_path: "$(arg operator_labels)"}
    required: true
