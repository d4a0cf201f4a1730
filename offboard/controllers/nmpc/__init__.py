"""``nmpc``: nonlinear MPC by real-time iteration on the full quaternion model (``rti.py``)."""

from .rti import NonlinearMPC

__all__ = ["NonlinearMPC"]
