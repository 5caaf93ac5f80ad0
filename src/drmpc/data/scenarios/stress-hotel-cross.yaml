# Stress set: recorded pedestrians of the ETH "hotel" log (built-in), replayed as logged.
# They walk along +-y on a pavement around x = -1.5..3.6 m of the log (median (1.5, -2.8)),
# and about a quarter of the logged positions are people standing; the offset moves the
# median to the origin, so the path (-4, 0) -> (4, 0) crosses the pavement.
name: stress-hotel-cross
path: [[-4.0, 0.0], [4.0, 0.0]]
corridor_width: 3.2
humans:
  model: replay
  replay: hotel
  replay_offset: [-1.5, 2.8, 0.0]
