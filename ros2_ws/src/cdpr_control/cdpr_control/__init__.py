"""RES-ISS-CLF-QP, CLF-QP and PID-QP controllers and the QP tension allocator for CDPRs."""
