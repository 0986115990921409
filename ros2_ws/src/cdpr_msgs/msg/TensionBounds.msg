# Time-varying tension bounds managed by the collision tension manager (100 Hz).
uint8 NOMINAL=0    # every upper bound at tau_max
uint8 REDUCING=1   # upper bound of `cable` falling along s(t)
uint8 REDUCED=2    # upper bound of `cable` held at its lowest (tau_min or the feasible limit)
uint8 RESTORING=3  # upper bound of `cable` rising back to tau_max
std_msgs/Header header
# Lower bounds tau_min [N], one per cable.
float64[] lower
# Upper bounds (I - S(t)) tau_max [N], one per cable.
float64[] upper
# Number of the managed (collided) cable, 1..m; 0 = none.
uint8 cable
# One of the phase constants above.
uint8 phase
# Schedule value s(t) in [0, 1] (dimensionless): 0 = nominal, 1 = fully reduced.
float64 schedule
# True when the feasibility supervisor stopped the reduction above tau_min.
bool limited_by_feasibility
# Lowest upper bound [N] the supervisor found feasible for `cable` (tau_min when not limited).
float64 feasible_limit
# Lowest upper bound [N] per cable over the interval a command computed now is held (the control
# period; from the known schedule): what the controller and allocator command against. Empty = upper.
float64[] upper_held
