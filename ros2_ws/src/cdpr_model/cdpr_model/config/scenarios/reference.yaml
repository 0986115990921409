# Reference scenario (docs/design.md §10): CRAFT pick-and-place with a human arm in the workspace.
name: reference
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
obstacle:                    # the arm: finite cylinder
  center: [1.2082, 1.8405, 1.5365]        # m
  axis: [0.7987, -0.6017, 0.0]
  radius: 0.05                            # m
  length: 0.6                             # m
push: null
payload_mass: null           # kg; null = the description's mass
