# Desired output trajectory y_d(t) of the controller at 50 Hz.
std_msgs/Header header
# y_d = [x, y, z] [m] and [roll, pitch, yaw] [rad] (ZYX Euler angles), world frame.
float64[6] pose
# dy_d/dt = [m/s] x3, [rad/s] x3 (Euler-angle rates).
float64[6] velocity
# d2y_d/dt2 = [m/s^2] x3, [rad/s^2] x3 (Euler-angle accelerations).
float64[6] acceleration
