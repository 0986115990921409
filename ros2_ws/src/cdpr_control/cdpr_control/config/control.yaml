# Controller gains and QP weights of cdpr_control (docs/design.md §6). SI units.
# Write exponents with a sign (1.0e+8, not 1.0e8): YAML 1.1 reads 1.0e8 as a string.
clf:                     # CARE (15): F^T P + P F - P G R^-1 G^T P + Q = 0
  q: 25.0                # Q = q I12
  r: 1.0                 # R = r I6
res_iss_clf_qp:          # RES-ISS-CLF-QP (17)/(18)
  epsilon: 0.5           # RES rate parameter, V_eps decays at c3/eps
  epsilon_bar: 1.7       # ISS gain: (1/eps_bar)||L_GV||^2 on the left of the CLF row. At 50 Hz keep
                         # eps_bar > p22 T_c = 0.118 (sampled-data limit of the ISS damping 2 p22/eps_bar)
  regularization: 1.0e-5 # lambda on ||u||^2 [(m/s^2)^2/N^2]. G_p has rank 6 < m = 8, lambda makes the QP
                         # strictly convex. Its bias on the output acceleration at hover is 3.4e-3 m/s^2
                         # (1e-4: 3.4e-2, tracking RMS 0.62 mm; 1e-5: 0.48 mm; 1e-6: 0.47 mm but 33 solver
                         # iterations instead of 7; 1e-7: 200-800 iterations)
  slack_weight: 1.0e+8   # p_delta on delta^2. delta ~ z/(2 p_delta) ~ 1e-8 1/s at every free-run tick (< 0.1 %
                         # of the CLF row's terms); 1e+6 gives 1e-6 (up to 6 % at small errors); tracking is
                         # the same from 1e+6 up; the QP is solved in delta_s = sqrt(p_delta) delta (scaled)
clf_qp:                  # nominal CLF-QP: eps = 1, no ISS term
  epsilon: 1.0
  regularization: 1.0e-5
  slack_weight: 1.0e+8
res_iss_clf_qp_do:       # RES-ISS-CLF-QP + disturbance observer (eps, eps_bar, weights of res_iss_clf_qp)
  observer_bandwidth: 9.959 # L [rad/s] of d_hat_dot = L (d - d_hat), by the noise-gain rule of
                           # cdpr_control.variants.noise_matched_bandwidth at T_c = 0.02 s: the observer's gain
                           # from velocity noise to d_hat, (beta/T) sqrt(2/(2 - beta)), beta = 1 - exp(-L T),
                           # equals the CLF's own velocity-noise gain (its damping d = 9.468 1/s). At 100 Hz
                           # control the rule gives 9.72 rad/s. (Before: 20.0, L T = 0.4 a priori.)
pid:                     # a = yd_ddot - kd e_dot - kp e - ki int(e), per axis x y z roll pitch yaw
  kp: 300.0              # 1/s^2   triple closed-loop pole at -10 rad/s: (s + 10)^3 = s^3 + 30 s^2 + 300 s + 1000
  ki: 1000.0             # 1/s^3   (w T_c = 0.2 at 50 Hz). Free reference: RMS 0.015 mm; w = 5: 0.07 mm,
  kd: 30.0               # 1/s     w = 3: 0.25 mm (all far below the 2 mm bar; tuned on "free" only)
  integral_limit: 0.01   # |int e| bound [m s, rad s] (anti-windup; ki * limit = 10 m/s^2)
  lyapunov_epsilon: 0.5  # eps of the RES-CLF V_eps logged for comparison (no effect on control)
  feedback_saturation: false # true: PID-QP saturates a wrench the allocator cannot produce to the compensation +
                         # s* x feedback (s* the largest producible: the scaled fallback's LP), integral held
                         # (docs/design.md §6). Off by default, the paper's baseline: never reached in the bundled
                         # scenarios (bit-identical either way), it recovers from a 0.3 s stall, but it changes
                         # the contact campaign's pid rows, not always for the better (docs/notes/s8-pid.md)
qp:                      # proxsuite settings of every controller / allocator QP
  eps_abs: 1.0e-9
  eps_rel: 0.0
  max_iter: 1000
allocator:               # tension distribution (1)
  wrench_tolerance: 1.0e-6             # ||W tau - w|| [N, N m] still counted as feasible
  least_squares_regularization: 1.0e-10 # rho of the infeasible fallback min ||W tau - w||^2 + rho ||tau||^2
  infeasible_fallback: least_squares   # least_squares (docs/design.md §7) or scaled (keep the hold wrench, scale the rest)
