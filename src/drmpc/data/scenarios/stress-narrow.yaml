# Stress set: a narrow corridor, 2.0 m wide instead of the paper's 3.2 m (the safety-corridor
# raise at 0.8 m from the path instead of 1.4 m), on the line-up path among six ORCA walkers:
# there is little room to step aside for the people.
name: stress-narrow
path: [[0.0, -4.0], [0.0, 4.0]]
corridor_width: 2.0
humans:
  count: 6
  model: orca
