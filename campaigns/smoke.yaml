# Smoke campaign: 24 short samples (4 s of the reference path), contact and contact-free,
# every controller, managed and unmanaged, ideal and realistic sensing (with and without tracker). `cdpr campaign campaigns/smoke.yaml --out runs/smoke`
name: smoke
seed: 20261215
samples: 24
base_scenario: reference      # bundled name or a scenario YAML (start pose, rates, way-points)
duration: 4.0                 # s, run length (null = the whole sampled path)
obstacle:
  contact_probability: 0.7    # the rest miss every cable by miss_margin
  cables: [1, 2, 3, 4, 5, 6, 7, 8]
  radius: [0.03, 0.08]        # m
  length: [0.4, 0.8]          # m
  hit_time: [0.8, 2.5]        # s, first contact on the nominal path
  along_cable: [0.3, 0.75]    # contact point along A_i -> B_i
  withdraw_probability: 0.5
  contact_duration: [0.5, 1.5]   # s, then the arm withdraws
  withdraw_speed: [0.2, 0.6]     # m/s
  miss_margin: 0.05              # m
push:
  probability: 0.2
  force: [5.0, 25.0]          # N
  start_time: [1.0, 3.0]      # s
  duration: [0.3, 0.8]        # s
payload: [-0.3, 0.3]          # relative change of the plant's mass (controllers keep the nominal)
trajectory:
  waypoint_jitter: 0.08       # m, per coordinate
  speed_scale: [0.9, 1.2]
controllers: [res_iss_clf_qp, clf_qp, pid]
management: [true, false]
sensing:                      # mode (cdpr_sim.sensing) -> SensingConfig overrides; seed = the sample's seed
  ideal: {}                   # exact state from the plant
  realistic: {}               # encoders + winch-current tensions -> state_estimator (FK by LM) -> detection
  realistic_tracker: {}       # the same + a 100 Hz optical tracker fused by the estimator
