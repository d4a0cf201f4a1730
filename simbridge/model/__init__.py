"""The vocabulary both sides share, with no I/O and no MAVLink: vehicle parameters and their
config loader, the thrust curve, Hamilton quaternions (w, x, y, z)."""
