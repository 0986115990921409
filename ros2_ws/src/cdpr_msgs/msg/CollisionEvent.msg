# Output of the collision detector, published at the plant rate (100 Hz).
uint8 NONE=0      # no contact
uint8 CABLE=1     # human-cable contact (a cable is deflected); only this kind releases a cable
uint8 PLATFORM=2  # contact on the platform (external wrench without length residual)
uint8 PAYLOAD=3   # payload change (persistent vertical force without length residual)
std_msgs/Header header
# True while a contact of any kind is detected.
bool in_collision
# Number of the identified cable, 1..m; 0 = none.
uint8 cable
# One of the kind constants above.
uint8 kind
# Time of the detected onset of the current (or last) contact; zero when none yet.
builtin_interfaces/Time onset
# Time the end of the last contact was detected; zero while in contact or when none yet.
builtin_interfaces/Time end
# Length residual r_i = l_meas,i - ||A_i - B_i(p, theta)|| [m], one per cable.
float64[] residual
# Wrench residual (measured tension wrench minus model wrench) [N, N m], world frame.
float64[6] wrench_residual
