# Variant "push": no obstacle; 20 N along +x on the platform from t = 4.0 s for 1 s (docs/design.md §10).
name: push
robot: craft.yaml            # bundled description or a path relative to this file
rates: {plant_hz: 100.0, control_hz: 50.0}
duration: 9.12               # s
start:
  position: [1.784, 2.230, 0.869]   # m, at rest
  orientation: [0.0, 0.0, 0.0]      # rad, ZYX (roll, pitch, yaw)
trajectory:                  # minimum-jerk segments start -> W1 -> W2 -> W3
  waypoints:
    - [1.30, 2.30, 0.60]     # W1 pick
    - [2.40, 2.40, 1.10]     # W2 lift and transfer
    - [2.50, 3.00, 0.60]     # W3 place
  segment_durations: [3.04, 3.04, 3.04]   # s
  orientation: [0.0, 0.0, 0.0]            # rad, theta_d
obstacle: null
push:                        # a human pushes the platform along +x
  start_time: 4.0                         # s
  duration: 1.0                           # s, ramps included
  ramp: 0.2                               # s, smooth ramps up and down
  force: [20.0, 0.0, 0.0]                 # N, world
  torque: [0.0, 0.0, 0.0]                 # N m
payload_mass: null           # kg; null = the description's mass
