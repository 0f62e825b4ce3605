# The door is slid shut again after the arm has taken both objects out: ABCDEF from door open,
# cup and ball inside (plan: A and B in either order, C, D, F). When C (ball into cup) starts,
# both objects are out and the door is closed, so the robot must open it again (I E) before D.
task: ABCDEF
door: open
objects:
  cup: {region: inside}
  ball: {region: inside}
events:
  - {on_action: C, door: closed}
