# The door is slid shut again after the arm has taken both objects out: ABCDEF from door open,
# cup and ball inside (plan: A and B in either order, C, D, F). At the first action start at
# which cup and ball both lie outside the cabinet (the arm is then outside too), the door is
# closed, so the robot must open it again (I E) before D. The trigger is a fact of the world,
# not the start of C: the model may take the ball for C straight from the cabinet, and a door
# shut then would close on the arm.
task: ABCDEF
door: open
objects:
  cup: {region: inside}
  ball: {region: inside}
events:
  - {on_action: "*", when_out: [cup, ball], door: closed}
