# Controller gains and QP weights of cdpr_control (DESIGN section 6). SI units.
clf:                     # CARE (15): F^T P + P F - P G R^-1 G^T P + Q = 0
  q: 25.0                # Q = q I12
  r: 1.0                 # R = r I6
res_iss_clf_qp:          # RES-ISS-CLF-QP (17)/(18)
  epsilon: 0.5           # RES rate parameter, V_eps decays at c3/eps
  epsilon_bar: 1.7       # ISS gain: (1/eps_bar)||L_GV||^2 on the left of the CLF row
  regularization: 1.0e-6 # lambda on ||u||^2 [(m/s^2)^2/N^2]
  slack_weight: 1.0e+6   # p_delta on delta^2
clf_qp:                  # nominal CLF-QP: eps = 1, no ISS term
  epsilon: 1.0
  regularization: 1.0e-6
  slack_weight: 1.0e+6
pid:                     # a = yd_ddot - kd e_dot - kp e - ki int(e), per axis x y z roll pitch yaw
  kp: 300.0              # 1/s^2
  ki: 1000.0             # 1/s^3
  kd: 30.0               # 1/s
  integral_limit: 0.01   # |int e| bound [m s, rad s] (anti-windup)
  lyapunov_epsilon: 0.5  # eps of the RES-CLF V_eps logged for comparison (no effect on control)
qp:                      # proxsuite settings of every controller / allocator QP
  eps_abs: 1.0e-9
  eps_rel: 0.0
  max_iter: 1000
allocator:               # tension distribution (1)
  wrench_tolerance: 1.0e-6             # ||W tau - w|| [N, N m] still counted as feasible
  least_squares_regularization: 1.0e-10 # rho of the infeasible fallback min ||W tau - w||^2 + rho ||tau||^2
