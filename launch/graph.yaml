# The full closed-loop graph (docs/interfaces.md). Start with
#   .venv/bin/sil-launch launch/graph.yaml --task C --rtf 2.0 [--record]
# `--driver external` leaves out the simulator bridge: a real arm + camera driver provides its
# topics. Models: embedding:=PATH predictor:=PATH; primitives:=linear_baseline runs without
# learned DS models.
arguments:
  embedding: models/embedding_manip.pt
  predictor: ""               # empty: models/<task>/seq2seq_sl20.pt
  primitives: learned
  primitives_dir: models/primitives
  queue_rule: paper
  queue_min_repeats: 2
  max_input_age_s: 1.0
  sim_time: true              # false for a driver that publishes no /clock (--driver external)
  lockstep: true              # the simulator waits for each controller tick (sim only)
global_parameters:
  use_sim_time: "$(arg sim_time)"
nodes:
  - name: sim_bridge
    module: sim_bridge.sim_bridge_node
    if: "$(arg driver) == sim"
    parameters: [../config/sim_bridge.yaml]
    overrides: {use_sim_time: false, task: "$(arg task)", scenario: "$(arg scenario)",
                seed: "$(arg seed)", rtf: "$(arg rtf)", lockstep: "$(arg lockstep)"}
    required: true
  - name: perception
    module: perception.perception_node
    parameters: [../config/perception.yaml]
    respawn: true
    respawn_delay: 0.5
  - name: embedding
    module: symbol_predictor.embedding_node
    parameters: [../config/embedding.yaml]
    overrides: {model_path: "$(arg embedding)"}
    respawn: true
    respawn_max: 3
  - name: symbol_predictor
    module: symbol_predictor.symbol_predictor_node
    parameters: [../config/symbol_predictor.yaml]
    overrides: {task: "$(arg task)", model_path: "$(arg predictor)"}
    respawn: true
    respawn_max: 3
  - name: action_queue
    module: symbol_predictor.action_queue_node
    parameters: [../config/action_queue.yaml]
    overrides: {task: "$(arg task)", rule: "$(arg queue_rule)",
                min_repeats: "$(arg queue_min_repeats)"}
    respawn: true
  - name: dsp_controller
    module: dsp_primitives.dsp_controller_node
    parameters: [../config/dsp_controller.yaml]
    overrides: {task: "$(arg task)", primitives: "$(arg primitives)",
                primitives_dir: "$(arg primitives_dir)", max_input_age_s: "$(arg max_input_age_s)"}
    respawn: true
    respawn_max: 3
