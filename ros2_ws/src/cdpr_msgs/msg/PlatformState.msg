# Measured (or simulated) state of the platform. Produced by the plant/driver at 100 Hz.
# header.stamp: time of the measurement; header.frame_id: "world".
std_msgs/Header header
# Position [m] of the platform reference point in the world frame and orientation (unit quaternion).
geometry_msgs/Pose pose
# ZYX Euler angles [rad]: x = roll (phi), y = pitch (theta), z = yaw (psi); R = Rz(psi) Ry(theta) Rx(phi).
geometry_msgs/Vector3 euler_zyx
# linear = platform velocity [m/s], angular = angular velocity omega [rad/s], both in the world frame.
geometry_msgs/Twist twist
