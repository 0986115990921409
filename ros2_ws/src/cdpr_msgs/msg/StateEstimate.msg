# Output of the state_estimator beside `state` (same stamp): what the detector needs of the FK
# and the tracker fusion (cdpr_collision.estimation). Published when the pose is estimated.
std_msgs/Header header
# Pose from forward kinematics of the encoders alone: x y z [m], roll pitch yaw [rad].
float64[6] fk_pose
# FK residual l - l(fk_pose) per cable [m] (stretch-compensated lengths; in the null space of J^T).
float64[] residual
# RMS of the residual [m], Levenberg-Marquardt iterations, convergence flag.
float64 fit_rms
uint32 iterations
bool converged
# True once a tracker sample has been fused; then tracker_innovation = tracker pose minus the FK
# pose of the same capture stamp (tracker_stamp) [m, rad], and bias = the filtered FK bias.
bool tracker_valid
builtin_interfaces/Time tracker_stamp
float64[6] tracker_innovation
float64[6] bias
