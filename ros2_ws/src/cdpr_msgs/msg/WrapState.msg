# Ground truth of cable wrapping on the obstacle (simulator only; evaluation, never control).
std_msgs/Header header
# True for each cable currently wrapped on the obstacle.
bool[] wrapped
# True path length A -> C -> helix -> D -> B [m] (equals straight_length when not wrapped).
float64[] wrapped_length
# Straight length ||A_i - B_i|| [m].
float64[] straight_length
# Contact point C_i (near the exit point A_i) [m], world; A_i when not wrapped.
geometry_msgs/Point[] point_c
# Contact point D_i (near the platform anchor B_i) [m], world; B_i when not wrapped.
geometry_msgs/Point[] point_d
# Total force of the cables on the obstacle [N], world frame.
geometry_msgs/Vector3 obstacle_force
# Obstacle centre [m] and orientation (local z = cylinder axis).
geometry_msgs/Pose obstacle_pose
# True when an obstacle exists in the scenario.
bool obstacle_present
