# Stress set: one person standing on the centreline of the paper's line-up path (the path of
# examples/scenarios/line-up-static.yaml, with one person instead of two), among the paper's
# six ORCA walkers. The robot must leave the path to pass and come back to it.
name: stress-stand-one
path: [[0.0, -4.0], [0.0, 4.0]]
corridor_width: 3.2
humans:
  count: 6
  model: orca
  static: [[0.0, 0.0]]
