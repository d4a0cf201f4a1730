"""The offset-free steady target of the NMPC (``observer.steady_target``, issue 12 third round).

The tracking MPC moves the zero of its cost to where the observer's estimates say the vehicle
must be (``tracking/target.py``, ``TrackingMPC._steady_target``); ``NonlinearMPC.update``
replaced that ``update`` and never applied it, so ``full`` flew bit-identically to ``none``.
Here the same target, with the same functions (``steady_feedforward``, ``axial_force``,
``attitude_target``), in the real-time iteration's terms. The NMPC's model is absolute: the
estimated force and torque are already in its dynamics (``model.py``), so nothing of the
QP's dynamics changes (tracking moves them out of its affine term ``cdist``; here there is
none). Only the cost's zero moves:

- **thrust / torque** (``thrust`` and ``full``): the feedforward the inputs are weighted
  against gains the estimated force along each stage's thrust axis (with the thrust gain) and,
  in motors, the motors' share of ``-d_torque``; the cold-start guess starts there too;
- **attitude** (``full``): the force across the thrust axis tilts the thrust axis by
  ``attitude_target``; the guess's error against the reference (the state cost's argument,
  ``e + dx``, stages 1..N) is taken against the reference plus that tilt: ``e - x_t``.
"""

from __future__ import annotations

import numpy as np

from ..tracking.target import attitude_target, axial_force


def steady_attitude_error(
    R: np.ndarray,
    d_force: np.ndarray,
    thrust_N: np.ndarray,
    min_thrust_N: float,
    err: np.ndarray,
) -> np.ndarray:
    """The guess's error (N, 12) at stages 1..N against the reference tilted to hold the force
    across the thrust axis. ``R`` (N, 3, 3) and ``thrust_N`` (N,) the reference's at stages
    1..N; ``err`` is not changed."""
    f_perp = d_force - axial_force(R, d_force)[:, None] * R[:, :, 2]
    out = err.copy()
    out[:, 6:9] -= attitude_target(R, f_perp, thrust_N, min_thrust_N)
    return out
