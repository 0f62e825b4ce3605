# Launch description used by the infrastructure tests (docs/launcher.md explains the format).
arguments:
  text: from-arg
  rate: 10.0
nodes:
  - name: talker
    script: talker.py
    parameters: [talker.yaml]
    overrides: {text: "$(arg text)", rate_hz: "$(arg rate)"}
    respawn: true
    respawn_delay: 0.5
  - name: listener
    script: listener.py
    respawn: false
