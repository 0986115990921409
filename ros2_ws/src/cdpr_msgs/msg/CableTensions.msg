# Cable tension command [N], one entry per cable ordered by cable number (index k = cable k+1).
# header.stamp equals the stamp of the PlatformState it was computed from.
std_msgs/Header header
float64[] tension
