# Stress set: the paper's qualitative OOD test (Section VI-C), as in
# examples/scenarios/line-up-static.yaml: two people standing on the line-up path, 3 m apart,
# among the paper's six ORCA walkers.
name: stress-stand-two
path: [[0.0, -4.0], [0.0, 4.0]]
corridor_width: 3.2
humans:
  count: 6
  model: orca
  static: [[0.0, -1.5], [0.0, 1.5]]
