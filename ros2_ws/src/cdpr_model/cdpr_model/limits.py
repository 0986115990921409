"""Plausibility limits of values received from other processes (messages, sockets).

Far beyond anything physical for a CDPR, small enough that no downstream computation overflows:
a finite 1e308 is as harmful as a NaN, so inputs beyond these magnitudes are rejected.
"""

MAX_STATE_ABS = 1e3  # m, rad, m/s, rad/s (pose, twist, cable lengths and rates)
MAX_TENSION_ABS = 1e5  # N (tensions and their bounds)
MAX_WRENCH_ABS = 1e6  # N, N m
MAX_RESIDUAL_ABS = 1e3  # m (length residuals)
