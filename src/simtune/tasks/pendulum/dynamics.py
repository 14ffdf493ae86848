"""Per-axis inverted-pendulum dynamics, the LQR design and the exact ZOH linearization.

Notation (one axis; the two horizontal axes share the same equations):
    φ, φ'      pole angle from the vertical [rad] and its rate; φ > 0 leans the tip towards +p
    p, p'      base (end-effector) position [m] and velocity along the axis
    u          commanded base acceleration [m/s²] (held constant over a 10 ms control step)
    ν          actual base acceleration [m/s²]; ν = u unless the actuator lags (τ > 0)
    L_e        equivalent length J/(m l) [m]; J pivot inertia [kg m²], m mass, l pivot-to-COM
    ξ          pivot friction [N m s/rad]; c = ξ/J the friction rate [1/s]
    τ          actuator lag time constant [s]: τ ν' = u − ν
    g          9.81 m/s²

    φ'' = (m l/J)(g sin φ − ν cos φ) − (ξ/J) φ' = (g sin φ − ν cos φ)/L_e − c φ',   p'' = ν
    linearized: φ'' = (g φ − ν)/L_e − c φ'   (the LQR design model uses c = 0, τ = 0)
    controller: u = F·(φ̂, φ̂', p − p0, p') + a, with F = −K from the continuous-time Riccati equation
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from simtune.tasks.protocol import Array

__all__ = [
    "CONTROL_PERIOD",
    "GRAVITY",
    "LQR_GAIN",
    "linear_plant",
    "lqr_gain",
    "zoh_discretize",
]


GRAVITY: float = 9.81
"""Gravitational acceleration g [m/s²]."""

CONTROL_PERIOD: float = 0.01
"""Control and sensing period [s] (100 Hz zero-order hold)."""


LQR_GAIN: Array = np.array([45.4168524, 11.9243613, 3.16227766, 5.74072409])
"""The paper's published per-axis gain F_v (franka_pendulum's config), used by the controller in
every world; :func:`lqr_gain` with its defaults reproduces it to 7 digits."""
LQR_GAIN.flags.writeable = False


def lqr_gain(L_e: float = 0.63175, Q: float | Array = 10.0, R: float = 1.0) -> Array:
    """Per-axis LQR gain of the linear design model, as used by the paper's balancing controller.

    Solves the continuous-time algebraic Riccati equation for φ'' = (g φ − u)/L_e, p'' = u with
    state (φ, φ', p − p0, p') and returns F = −R⁻¹BᵀP, so that the stabilizing law is u = +F·x.
    With the defaults this is the paper's F_v = (45.4168524, 11.9243613, 3.16227766, 5.74072409).

    Args:
        L_e: Equivalent length J/(m l) of the design model [m].
        Q: State weight, a scalar (times the 4 x 4 identity) or a `4 x 4` matrix.
        R: Input weight (a positive scalar).

    Returns:
        `4` gains F (positive for the paper's model) in the order (φ, φ', p − p0, p').

    Raises:
        ValueError: If `L_e` or `R` is not positive, or `Q` has the wrong shape.
    """
    if not np.isfinite(L_e) or L_e <= 0:
        raise ValueError(f"L_e must be a positive length, got {L_e!r}")
    if not np.isfinite(R) or R <= 0:
        raise ValueError(f"R must be a positive scalar, got {R!r}")
    state_weight = np.asarray(Q, dtype=np.float64)
    if state_weight.ndim == 0:
        state_weight = float(state_weight) * np.eye(4)
    if state_weight.shape != (4, 4):
        raise ValueError(f"Q must be a scalar or 4 x 4, got shape {state_weight.shape}")
    A, B = linear_plant(L_e)
    P = scipy.linalg.solve_continuous_are(A, B, state_weight, np.array([[float(R)]]))
    return -(B.T @ P).ravel() / float(R)


def linear_plant(
    L_e: float, friction_rate: float = 0.0, actuator_lag: float = 0.0
) -> tuple[Array, Array]:
    """Continuous-time linearization x' = A x + B u of one axis about the upright pole.

    The state is (φ, φ', p, p') without actuator lag and (φ, φ', p, p', ν) with it.

    Args:
        L_e: Equivalent length J/(m l) [m].
        friction_rate: c = ξ/J [1/s].
        actuator_lag: τ [s]; 0 means ν = u.

    Returns:
        `A` (`n x n`) and `B` (`n x 1`), n = 4 or 5.
    """
    A = np.zeros((4, 4))
    A[0, 1] = 1.0
    A[1, 0] = GRAVITY / L_e
    A[1, 1] = -friction_rate
    A[2, 3] = 1.0
    # The base acceleration enters the pole as −ν/L_e and the base as +ν.
    drive = np.array([0.0, -1.0 / L_e, 0.0, 1.0])
    if actuator_lag == 0.0:
        return A, drive[:, None]
    A5 = np.zeros((5, 5))
    A5[:4, :4] = A
    A5[:4, 4] = drive
    A5[4, 4] = -1.0 / actuator_lag
    B5 = np.zeros((5, 1))
    B5[4, 0] = 1.0 / actuator_lag
    return A5, B5


def zoh_discretize(A: Array, B: Array, dt: float = CONTROL_PERIOD) -> tuple[Array, Array]:
    """Exact zero-order-hold discretization x_{k+1} = A_d x_k + B_d u_k.

    Uses the block exponential expm([[A, B], [0, 0]] dt) = [[A_d, B_d], [0, I]].

    Args:
        A: `n x n` continuous state matrix.
        B: `n x m` continuous input matrix.
        dt: Hold period [s].

    Returns:
        `A_d` (`n x n`) and `B_d` (`n x m`).
    """
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A
    block[:n, n:] = B
    exponential = scipy.linalg.expm(block * dt)
    return exponential[:n, :n], exponential[:n, n:]
