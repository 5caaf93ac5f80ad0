# Stress set: two people standing on either side of the centreline of a straight 10 m path,
# nobody walking: the first is just left of the path, the second right of it, so the robot
# passes the first on one side and the second on the other (as in
# examples/scenarios/static-on-path.yaml, with both people nearer the centreline).
name: stress-stand-sides
path: [[0.0, 0.0], [10.0, 0.0]]
corridor_width: 3.2
humans:
  count: 0
  model: orca
  static: [[3.5, 0.3], [7.0, -0.3]]
