"""The steady-state target of the tracking MPC under the observer's estimates (offset-free
MPC: Pannocchia and Rawlings, "Disturbance models for offset-free model-predictive control",
AIChE J. 2003; Maeder, Borrelli, Morari, "Linear offset-free MPC", Automatica 2009).

Without it the estimated force and torque entered the QP only as an affine term: holding
against them needs an input away from the feedforward (and, for a force across the thrust
axis, an attitude away from the reference), and both are penalized, so the optimum left a
steady position error that no observer bandwidth can remove. Measured on the helix with
mass +20 % and inertia -20 % (`mass_inertia` plant, motors): a constant 1.25 mm in z, while
the force estimate had converged (1.18 N) within a second; the geometric controller's
integral has no such penalty (0.24 mm).

The target moves the zero of the cost to where the estimates say the vehicle must be:

- **thrust** (``stage_thrust``): the estimated force's component along each stage's thrust
  axis goes into the thrust feedforward (with the thrust gain), as the adaptation's drag
  force already did;
- **attitude** (``attitude_target``): the force across the thrust axis needs the thrust axis
  tilted by ``e3 x d_theta = -R^T f_perp / T`` (small angle, body frame);
- **torque** (motors): the torque estimate goes into the motors' feedforward.

The attitude target is a change of variables ``x' = x - x_t``: the QP's dynamics stay exact
(``c'_k = c_k + Ad_k x_t,k - x_t,k+1``), only the cost's zero moves.
"""

from __future__ import annotations

import numpy as np

MAX_TILT_RAD = 0.3  # bound on the target's attitude offset (a force the thrust cannot tilt to)


def axial_force(R: np.ndarray, force: np.ndarray) -> np.ndarray:
    """The component along each stage's body z (n,) of a world force (3,) or (n, 3): the
    thrust (-T b3) grows by this much to cancel it."""
    return np.einsum("ni,...i->n", R[:, :, 2], force)


def attitude_target(
    R: np.ndarray, f_perp: np.ndarray, thrust_N: np.ndarray, min_thrust_N: float
) -> np.ndarray:
    """Body-frame attitude offsets (n, 3) that tilt each stage's thrust ``thrust_N`` (n,) to
    hold against the world force ``f_perp`` (n, 3) across its axis. The velocity row of the
    error model is ``(T / m) R [e3]x d_theta``, so ``e3 x d_theta = -R^T f / T``:
    ``d_theta_x = -f_b,y / T``, ``d_theta_y = f_b,x / T``."""
    fb = np.einsum("nji,nj->ni", R, f_perp)
    T = np.maximum(thrust_N, min_thrust_N)
    th = np.zeros(fb.shape)  # zeros_like's values (fb is float64), without its wrapper
    th[:, 0] = -fb[:, 1] / T
    th[:, 1] = fb[:, 0] / T
    # np.clip's values (NaN kept) without its wrapper's overhead
    return np.minimum(np.maximum(th, -MAX_TILT_RAD, out=th), MAX_TILT_RAD, out=th)


def shift_states(
    Ad: np.ndarray, cdist: np.ndarray, dx0: np.ndarray, xt: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The QP in ``x' = x - x_t`` (``xt`` (N + 1, 12), stage 0 = now): the initial error and
    the affine terms ``c'_k = c_k + Ad_k x_t,k - x_t,k+1``."""
    c = cdist + np.einsum("nij,nj->ni", Ad, xt[:-1]) - xt[1:]
    return dx0 - xt[0], c


def steady_feedforward(
    R: np.ndarray,
    d_force: np.ndarray,
    d_torque: np.ndarray,
    gain: float,
    ff: np.ndarray,
    G_inv: np.ndarray | None,
    T_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The feedforward (N, 4) with the estimated axial force (and, motors: ``G_inv`` given,
    the torque) cancelled, and the axial force per stage (N,). ``R`` (N, 3, 3) the reference's
    attitude at the stages 0..N-1; ``ff`` is not changed. The tracking MPC and the NMPC
    (``nmpc/steady.py``) both take their feedforward target from here."""
    fa = axial_force(R, d_force)
    if G_inv is not None:  # motors: W^2 per motor
        ff = ff + (fa / gain)[:, None] * G_inv[:, 0]
        ff = ff + G_inv[:, 1:4] @ -d_torque
    else:  # rates: the thrust fraction only (the rate loop holds the torque)
        ff = ff.copy()
        ff[:, 0] += fa / (gain * T_max)
    return ff, fa
