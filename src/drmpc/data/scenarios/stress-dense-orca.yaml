# Stress set: the line-up path in a dense ORCA crowd: twelve walkers (twice the paper's six)
# in the default arena of a file scenario (the path's box grown by 2.6 m: 5.2 m x 13.2 m).
name: stress-dense-orca
path: [[0.0, -4.0], [0.0, 4.0]]
corridor_width: 3.2
humans:
  count: 12
  model: orca
