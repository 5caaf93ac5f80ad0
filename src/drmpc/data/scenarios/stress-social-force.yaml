# Stress set: the line-up path among six social-force walkers (Helbing-Molnar), who push
# through instead of giving way as ORCA's cooperative humans do.
name: stress-social-force
path: [[0.0, -4.0], [0.0, 4.0]]
corridor_width: 3.2
humans:
  count: 6
  model: social_force
