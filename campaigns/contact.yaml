# Contact campaign: 1000 samples of 8 s over the whole reference path (sampled way-points, speed, payload,
# obstacle on each of the 8 cables or missing them all, pushes), every controller, managed and unmanaged,
# ideal and realistic sensing (with and without tracker). `cdpr campaign campaigns/contact.yaml --out runs/contact --workers 2`
# Cost (docs/notes/unify.md): CPU time per sample, measured on 56 samples of this spec under load 5-12,
# median 1.32 s, mean 1.27 s (ideal sensing 0.73 s, realistic 1.39 s, realistic_tracker 1.55 s on average;
# 8 s simulated each, nothing shortened): about 1000 x 1.27 s / 2 workers = 10.6 min on an otherwise idle
# 2-core machine (<= 15 min). Under load the wall time per sample was 1.3-5 x its CPU time.
name: contact
seed: 14
samples: 1000
base_scenario: reference      # bundled name or a scenario YAML (start pose, rates, way-points)
duration: 8.0                 # s, run length (null = the whole sampled path)
obstacle:
  contact_probability: 0.75   # the rest miss every cable by miss_margin
  cables: [1, 2, 3, 4, 5, 6, 7, 8]
  radius: [0.03, 0.08]        # m
  length: [0.4, 0.8]          # m
  hit_time: [1.0, 6.5]        # s, first contact on the nominal path
  along_cable: [0.3, 0.75]    # contact point along A_i -> B_i
  withdraw_probability: 0.5
  contact_duration: [0.5, 2.0]   # s, then the arm withdraws
  withdraw_speed: [0.2, 0.6]     # m/s
  miss_margin: 0.05              # m
push:
  probability: 0.15
  force: [5.0, 25.0]          # N
  start_time: [1.0, 6.0]      # s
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
