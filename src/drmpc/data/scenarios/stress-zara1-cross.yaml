# Stress set: recorded pedestrians of the UCY "zara01" log (built-in), replayed as logged.
# They walk along +-x in front of a shop, around y = 2.8..7.4 m of the log (median
# (6.8, 4.8)); the offset moves the median to the origin, so the line-up path
# (0, -4) -> (0, 4) crosses their flow.
name: stress-zara1-cross
path: [[0.0, -4.0], [0.0, 4.0]]
corridor_width: 3.2
humans:
  model: replay
  replay: zara1
  replay_offset: [-6.8, -4.8, 0.0]
