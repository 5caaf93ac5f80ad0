# A hallway with an S-bend shared with six ORCA walkers (the example of docs/scenarios.md).
# Load it with:  drmpc simulate --scenario examples/scenarios/hallway-s.yaml --policy mpc
name: hallway-s
path: [[0, 0], [4, 0], [6, 2], [10, 2]]   # polyline in metres, >= 2 points
closed: false                             # true: loop back to the start
corridor_width: 3.2                       # metres (the paper's simulator: 3.2)
humans:
  count: 6                                # roaming humans
  model: orca                             # orca | social_force | replay
  static: [[5.0, 1.0]]                    # one person standing in the bend
arena: [-2, -3, 12, 5]                    # where roaming humans spawn and pick goals
