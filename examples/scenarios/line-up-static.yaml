# The paper's qualitative OOD test (Section VI-C): one of its training paths (line-up, from
# (0, -4) to (0, 4)) and its crowd of six ORCA walkers, with two extra people standing
# directly on the path. Training never put anyone on the path standing still.
name: line-up-static
path: [[0.0, -4.0], [0.0, 4.0]]
corridor_width: 3.2
humans:
  count: 6
  model: orca
  static: [[0.0, -1.5], [0.0, 1.5]]
