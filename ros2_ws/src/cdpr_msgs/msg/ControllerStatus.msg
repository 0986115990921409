# Status of the output-tracking controller, one per control tick (50 Hz).
uint8 QP_SOLVED=0          # QP solved to tolerance
uint8 QP_MAX_ITER=1        # solver stopped at its iteration limit; fallback used
uint8 QP_INFEASIBLE=2      # primal or dual infeasible; fallback used
uint8 QP_NOT_RUN=3         # no QP (e.g. PID wrench or refused input)
uint8 QP_STALE_INPUT=4     # input older than allowed; no command issued
std_msgs/Header header
# Controller name: res_iss_clf_qp | clf_qp | pid.
string controller
# V_eps(eta) = eta^T P_eps eta (dimensionless mix of m and m/s).
float64 lyapunov
# dV/dt along the linear chain at the chosen u: L_FV + L_GV b [1/s].
float64 lyapunov_rate
# -(c3/eps) V_eps - (1/eps_bar) ||L_GV||^2 (no ISS term for CLF-QP) [1/s].
float64 lyapunov_bound
# Relaxation delta >= 0 of the CLF constraint [1/s].
float64 slack
# eta = [y - y_d; dy - dy_d] (12): [m] x3, [rad] x3, [m/s] x3, [rad/s] x3.
float64[] error
# One of the QP_* constants above.
uint8 qp_status
# Wall-clock time of the controller QP solve [s] (not deterministic).
float64 solve_time
# Tensions u [N] chosen by the controller QP (one per cable; empty for PID).
float64[] tension_proposal
# Commanded wrench W u (or the PID wrench) [N, N m], world frame, about the reference point.
geometry_msgs/Wrench wrench
# Number of solver iterations.
uint32 iterations
