# Variant "free": no obstacle, no push (nominal tracking).
name: free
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
push: null
payload_mass: null           # kg; null = the description's mass
