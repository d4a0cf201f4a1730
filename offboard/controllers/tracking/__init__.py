"""The tracking MPC (``mpc.py``) split by concern: its QP (``qp.py``), disturbance observer
(``observer.py``), latency predictor (``predict.py``), reference cache (``refcache.py``), and
the Euler-angle baseline built on it (``euler.py``)."""

from .euler import EulerMPC
from .mpc import TrackingMPC

__all__ = ["EulerMPC", "TrackingMPC"]
