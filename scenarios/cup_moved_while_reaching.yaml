# The cup is moved while the arm reaches for it: task C (cup and ball in front of the cabinet).
# When C (grasp the ball, carry it over the cup, drop it) starts, the cup is put at another free
# spot in front (drawn from the episode's seed, at least 6 cm from where it stood, clear of the
# ball), so the carry must follow the cup's new pose from perception. (Inside the cabinet there
# is no room to move the cup clear of the ball, hence task C.)
task: C
door: open
objects:
  cup: {region: front}
  ball: {region: front}
events:
  - {on_action: C, move: cup, to: {region: front}}
