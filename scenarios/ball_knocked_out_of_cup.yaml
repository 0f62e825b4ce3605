# The ball is knocked out of the cup: ABCD (door open, cup and ball inside; plan A B C D in some
# order). When D (carry cup with ball back in) starts, the ball lands in front of the cabinet at a
# fixed spot far from where A puts the cup, so the robot must put it into the cup again (H C).
task: ABCD
door: open
objects:
  cup: {region: inside}
  ball: {region: inside}
events:
  - {on_action: D, move: ball, to: {region: front, x: 0.42, y: 0.08}}
