# Fig. 6 (paper): a person puts the ball back into the cabinet while the arm places the cup in
# front of it. ABCDEF from door open, ball in front, cup inside (at the cabinet's right end, so
# there is room beside it): the only plan is G A, H C, G D, J F. When the arm turns to the ball
# (H, right after A has put the cup down), the ball is put back into the cabinet (a spot drawn
# from the episode's seed, clear of where the cup stood), so the robot must fetch it again (B)
# before it can put it into the cup.
task: ABCDEF
door: open
objects:
  cup: {region: inside, x: 0.685, y: -0.16}
  ball: {region: front}
events:
  - {on_action: H, move: ball, to: {region: inside}}
