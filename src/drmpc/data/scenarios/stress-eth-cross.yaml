# Stress set: recorded pedestrians of the ETH "eth" log (built-in), replayed as logged: they
# never react to the robot. Most of them walk along +-x in a band around y = 2..8 m of the
# log (median (5.4, 5.4)); the offset moves that median to the origin, so the line-up path
# (0, -4) -> (0, 4) crosses their flow at right angles.
name: stress-eth-cross
path: [[0.0, -4.0], [0.0, 4.0]]
corridor_width: 3.2
humans:
  model: replay
  replay: eth
  replay_offset: [-5.4, -5.4, 0.0]
