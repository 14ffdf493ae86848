"""Pole-tip reference curve, tip kinematics and the tracking cost (to be minimized).

Notation:
    (x_d, y_d)  Lissajous reference: x_d = 0.2 sin(ωt) cos(ωt) + 0.5, y_d = 0.12 sin(ωt)
    tip         base + ℓ (sin φ_x cos φ_y, sin φ_y cos φ_x), ℓ = 0.743 m (φ_x tilts along x)
    e           tip − reference, per sample t_k = k·10 ms, k = 0…1999
    l1          f = Σ_k (1.2 |e_x| + |e_y|) Δt                 (the paper's eq. (reward))
    euclidean   f = Σ_k √((1.2 e_x)² + e_y²) Δt                 (the published env's step cost)
    fall        a rollout whose |φ| exceeds the world's fall angle freezes: the tip stays where it
                was and keeps accruing error, and FALL_PENALTY is added once
(``cost="paper"`` and ``cost="reference"``, the earlier names of l1 and euclidean, still load.)
"""

from __future__ import annotations

import numpy as np

from simtune.tasks.pendulum.dynamics import CONTROL_PERIOD
from simtune.tasks.pendulum.policy import OMEGA
from simtune.tasks.protocol import Array
from simtune.tasks.switches import COST_FORM_SWITCH, CostForm

__all__ = [
    "COST_FORM_ALIASES",
    "COST_FORM_SWITCH",
    "FALL_PENALTY",
    "HOME",
    "X_WEIGHT",
    "CostForm",
    "check_cost_form",
    "reference_trajectory",
    "step_cost",
    "tip_position",
    "tracking_cost",
]

COST_FORM_ALIASES = COST_FORM_SWITCH.aliases
"""Earlier names of the ``cost`` switch (:mod:`simtune.tasks.switches`)."""
check_cost_form = COST_FORM_SWITCH.check

HOME: Array = np.array([0.5, 0.0])
"""Base home position (x0, y0) [m]: the LQR's set point and the centre of the reference."""
HOME.flags.writeable = False

X_WEIGHT: float = 1.2
"""Weight of the x error ("to encourage simultaneous growth in both directions")."""

_AXIS_WEIGHTS = np.array([X_WEIGHT, 1.0])

FALL_PENALTY: float = 10.0
"""Added once to the cost of a fallen rollout: about 3x the zero-weight cost 3.0558, so a fall is
always worse than doing nothing, however well the pole tracked before it fell."""


def reference_trajectory(times: Array) -> Array:
    """Lissajous tip reference (x_d, y_d) = (0.2 sin ωt cos ωt + 0.5, 0.12 sin ωt).

    Args:
        times: `T` sample times [s].

    Returns:
        `T x 2` reference positions [m].
    """
    phase = OMEGA * np.asarray(times, dtype=np.float64)
    return np.stack([0.2 * np.sin(phase) * np.cos(phase) + HOME[0], 0.12 * np.sin(phase)], axis=-1)


def tip_position(base: Array, angles: Array, tip_length: float) -> Array:
    """Pole-tip position tip = base + ℓ (sin φ_x cos φ_y, sin φ_y cos φ_x).

    This is the published env's formula with φ_x = angle index 1 and φ_y = angle index 0.

    Args:
        base: `... x 2` base positions (x, y) [m].
        angles: `... x 2` pole angles (φ_x, φ_y) [rad].
        tip_length: ℓ [m].

    Returns:
        `... x 2` tip positions [m].
    """
    sines = np.sin(angles)
    return base + tip_length * sines * np.cos(angles[..., ::-1])


def step_cost(tip: Array, reference_point: Array, form: CostForm = "l1") -> Array:
    """Instantaneous tracking error of `P` tips at one sample (integrand of the cost).

    l1: 1.2 |e_x| + |e_y|; euclidean: √((1.2 e_x)² + e_y²).

    Args:
        tip: `P x 2` tip positions [m].
        reference_point: `2` reference position (x_d, y_d) [m].
        form: ``"l1"`` or ``"euclidean"`` (or an earlier name, see :func:`check_cost_form`).

    Returns:
        `P` errors [m].
    """
    form = check_cost_form(form)
    error = tip - reference_point
    error *= _AXIS_WEIGHTS
    if form == "l1":
        return np.abs(error, out=error).sum(axis=1)
    return np.sqrt(np.square(error, out=error).sum(axis=1))


def tracking_cost(tips: Array, reference: Array, form: CostForm = "l1") -> Array:
    """Integrated tracking error of a batch of tip trajectories (no fall penalty).

    l1: Σ_k (1.2 |e_x| + |e_y|) Δt; euclidean: Σ_k √((1.2 e_x)² + e_y²) Δt.

    Args:
        tips: `T x P x 2` tip positions [m].
        reference: `T x 2` reference positions [m].
        form: ``"l1"`` or ``"euclidean"`` (or an earlier name, see :func:`check_cost_form`).

    Returns:
        `P` costs [m s].
    """
    form = check_cost_form(form)
    error = (tips - reference[:, None, :]) * _AXIS_WEIGHTS
    if form == "l1":
        per_step = np.abs(error).sum(axis=-1)
    else:
        per_step = np.sqrt(np.square(error).sum(axis=-1))
    return per_step.sum(axis=0) * CONTROL_PERIOD
