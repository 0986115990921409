# Kept in the repository so that tests/test_model.py checks the bundled description
# (cdpr_model/config/craft.yaml) against the published numbers with nothing outside the clone.
# Do not edit: this is the published data, transcribed from the source named below.
# CRAFT, the 8-cable suspended CDPR of LS2N: published geometry.
# Source: configuration "CRAFT_S_UC3_PARA_CENTER_STAND_C" in the public MATLAB simulator
# GaoHanbang/CDPR_dynamic_simulator (file CRAFT_configuration.mat). Exit points are in the
# world frame, anchors in the platform frame, metres. That source gives no mass, inertia or
# tension limits for the real robot; the values under `assumed` are the reference scenario's
# choices (its own simulation used 10 kg and tensions in [1, 100] N).
# Caution: that simulator computes the cable vector as A - (B + p) - R*B (anchor counted twice);
# the correct vector is A_i - p - R*b_i.
name: CRAFT
frame:            # outer bounds of the frame, m
  x: [-0.2, 3.76]
  y: [-0.2, 4.35]
  z: [0.0, 2.879]
exit_points:      # A_i, world frame, cable 1..8
  - [0.379246, 0.010343, 2.779730]
  - [0.057851, 0.313433, 2.777398]
  - [0.053163, 3.934676, 2.781767]
  - [0.365283, 4.251911, 2.784644]
  - [3.372919, 4.249848, 2.785986]
  - [3.689033, 3.950239, 2.783866]
  - [3.698086, 0.315394, 2.787400]
  - [3.385817, 0.008684, 2.782139]
anchors:          # b_i, platform frame, cable 1..8
  - [ 0.121099, -0.171834, -0.082869]
  - [-0.172986,  0.112785,  0.095558]
  - [-0.170257, -0.111372, -0.072766]
  - [ 0.113989,  0.172110,  0.093705]
  - [-0.117773,  0.172287, -0.072966]
  - [ 0.173139, -0.109110,  0.089804]
  - [ 0.171870,  0.117390, -0.074034]
  - [-0.109729, -0.172672,  0.091097]
platform_box: [0.28, 0.28, 0.20]           # m
home_position: [1.783945, 2.229656, 0.868886]
home_orientation_deg: [-0.025, -0.05, 0.032]   # published; the scenario starts at theta = 0
assumed:
  mass: 10.0                                 # kg
  inertia_diag: [0.0987, 0.0987, 0.1307]     # kg m^2, uniform box of that mass
  tension_min: 1.0                           # N
  tension_max: 100.0                         # N
