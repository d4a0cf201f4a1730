"""The Euler-angle baseline (controller type ``euler``), beside the tracking MPC it modifies."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from simbridge.model import quat

from .mpc import TrackingMPC


class EulerMPC(TrackingMPC):
    """The same MPC, but linearized once at hover with Euler angles (roll, pitch, yaw; ZYX)
    as the attitude state and their difference as the attitude error. It shares the flatness
    feedforward, the observer and the motor constraints, so side by side it shows what the
    quaternion error and the LTV model buy: near 90 degrees of pitch the Euler angles are
    singular and the hover model is wrong."""

    kind = "euler"
    attitude_target = False  # Euler-angle differences: target.py's offsets do not apply

    def _linearize(self, fr):
        """The base linearization at hover for every stage: R = 1, w = 0, T = m g. At hover
        small Euler angles equal the rotation vector, so x'' = -g pitch, y'' = g roll."""
        n = len(fr.t)
        hover = SimpleNamespace(
            t=fr.t,
            R=np.broadcast_to(np.eye(3), (n, 3, 3)),
            omega=np.zeros((n, 3)),
            thrust_N=np.full(n, self.vehicle.weight_N),
        )
        return super()._linearize(hover)

    def error_state(self, x: np.ndarray, fr, j: int) -> np.ndarray:
        e = np.array(quat.to_euler(x[6:10])) - np.array(quat.to_euler(fr.q[j]))
        e = (e + np.pi) % (2 * np.pi) - np.pi
        return np.concatenate([x[0:3] - fr.pos[j], x[3:6] - fr.vel[j], e, x[10:13] - fr.omega[j]])
