talker:
  ros__parameters:
    rate_hz: 10.0
    text: "from-yaml"
    width: 32
    height: 24
