# The trainer tests' scene: a 4 m straight path and two ORCA walkers, so that episodes are
# short (legs end, reset and recover within a few dozen steps) and each step is cheap.
name: tiny
path: [[0.0, -2.0], [0.0, 2.0]]
corridor_width: 3.2
humans:
  count: 2
  model: orca
