"""Collision detection, cable identification and time-varying tension-bound management for CDPRs."""
