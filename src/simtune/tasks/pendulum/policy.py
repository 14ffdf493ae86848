"""Rhythmic DMP feed-forward acceleration a(t) of the pendulum policy u = F x + a.

Notation:
    θ          24 weights; θ[:12] drive the x axis, θ[12:] the y axis
    ψ_i(t)     exp(h (cos(ω t − c_i) − 1)), von Mises basis, c_i = 2π i/12, i = 0…11
    ω          2π/T_s with the episode length T_s = 20 s
    normalized  a(t) = r Σ ψ_i w_i / Σ ψ_i with r = h = 1 (the paper's normalized rhythmic DMP)
    published   a(t) = 2 Σ ψ_i w_i with h = 12 (the published code: unnormalized, the env's ×2)
(``dmp="paper"`` and ``dmp="reference"``, the earlier names of the two forms, still load.)

The basis matrix M (`T x 12`, M[k, i] = basis i at t_k = k·10 ms, normalization and amplitude
folded in) does not depend on θ, so it is built once per form and a = M w.
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt

from simtune.tasks.pendulum.dynamics import CONTROL_PERIOD
from simtune.tasks.protocol import Array
from simtune.tasks.switches import DMP_FORM_SWITCH, DmpForm

__all__ = [
    "DMP_FORM_ALIASES",
    "DMP_FORM_SWITCH",
    "EPISODE_LENGTH",
    "N_BASIS",
    "N_STEPS",
    "N_WEIGHTS",
    "OMEGA",
    "PUBLISHED_SAFE_BOX",
    "PUBLISHED_SEARCH_BOX",
    "SAFE_BOX",
    "SEARCH_BOX",
    "DmpForm",
    "as_weight_batch",
    "basis_matrix",
    "check_dmp_form",
    "dmp_acceleration",
    "time_grid",
]

DMP_FORM_ALIASES = DMP_FORM_SWITCH.aliases
"""Earlier names of the ``dmp`` switch (:mod:`simtune.tasks.switches`)."""
check_dmp_form = DMP_FORM_SWITCH.check

N_BASIS: int = 12
"""Basis functions per axis."""

N_WEIGHTS: int = 2 * N_BASIS
"""Policy dimension D = 24."""

EPISODE_LENGTH: float = 20.0
"""Episode length T_s [s], also the DMP period."""

N_STEPS: int = 2000
"""Control steps per episode (20 s at 100 Hz)."""

OMEGA: float = 2.0 * np.pi / EPISODE_LENGTH
"""Angular frequency ω of the DMP and of the reference curve [rad/s]."""


def _symmetric_box(x_half_width: float, y_half_width: float) -> tuple[Array, Array]:
    """Read-only (lower, upper) `24` bounds ±half-width, x weights first."""
    upper = np.repeat([x_half_width, y_half_width], N_BASIS).astype(np.float64)
    lower = -upper
    lower.flags.writeable = upper.flags.writeable = False
    return lower, upper


# How the safe boxes were found (docs/pendulum.md, "Safe box"): the two axes do not interact, so
# the 2^12 sign patterns of one axis cover all 2^24 corners. Each half-width is the largest value
# on a 0.05 (normalized) or 0.01 (published) grid for which no corner falls in reality (two noise
# seeds) and every base stays >= 1.5 cm inside the workspace; the simulator (no clamp) never falls
# there, and 2048 uniform interior points per box confirm it. The binding pattern is the constant
# one: a ≡ w moves the base by −w/F_p (F_p = √10) and a base pinned on a wall lets the pole fall.
SAFE_BOX: tuple[Array, Array] = _symmetric_box(0.5, 1.0)
"""(lower, upper) weight box of the normalized DMP inside which the pole never falls in either
world.

Its best policy costs 1.29 (simulator) against 3.06 at θ = 0: good tracking needs zero-mean x
weights of ±3–5, far outside it. Use it when no evaluation may ever drop the pole."""

# docs/pendulum.md, "Search box": the tuned optima of both worlds lie in ±5 (linear-programming
# floors 0.094 in the simulator and 0.092 in noiseless reality; without bounds 0.077 and 0.073,
# but at weights of ±300), and they keep |φ| <= 0.013 rad and the base >= 7.5 cm inside the
# reality workspace in both worlds. Most of the box is NOT safe in reality (96 % of uniform points
# fall); the optimizer, starting at 0 with small steps, stays far from that part.
SEARCH_BOX: tuple[Array, Array] = _symmetric_box(5.0, 5.0)
"""(lower, upper) weight box the optimizer searches with the normalized DMP: ±5 for all 24
weights."""

PUBLISHED_SAFE_BOX: tuple[Array, Array] = _symmetric_box(0.18, 0.36)
"""The :data:`SAFE_BOX` of the published DMP (h = 12, unnormalized, ×2)."""

PUBLISHED_SEARCH_BOX: tuple[Array, Array] = PUBLISHED_SAFE_BOX
"""Search box of the published DMP: its safe box, which already contains near-perfect tracking
(simulator optimum 0.079)."""


def time_grid() -> Array:
    """The `T` sample times t_k = k·10 ms, k = 0…1999 (control, sensing and cost instants)."""
    return np.arange(N_STEPS) * CONTROL_PERIOD


def basis_matrix(form: DmpForm = "normalized") -> Array:
    """Read-only `T x 12` matrix M with a(t_k) = M[k] · w for one axis.

    normalized: M[k, i] = ψ_i(t_k) / Σ_j ψ_j(t_k) with h = 1; published: M[k, i] = 2 ψ_i(t_k),
    h = 12.

    Args:
        form: ``"normalized"`` or ``"published"`` (or an earlier name, see
            :func:`check_dmp_form`).

    Returns:
        `T x 12` float64 array (cached per canonical form; do not modify).
    """
    return _basis_matrix(check_dmp_form(form))


@functools.cache
def _basis_matrix(form: DmpForm) -> Array:
    centres = 2.0 * np.pi * np.arange(N_BASIS) / N_BASIS
    width = 1.0 if form == "normalized" else float(N_BASIS)
    psi = np.exp(width * (np.cos(OMEGA * time_grid()[:, None] - centres[None, :]) - 1.0))
    matrix = psi / psi.sum(axis=1, keepdims=True) if form == "normalized" else 2.0 * psi
    matrix.flags.writeable = False
    return matrix


def as_weight_batch(weights: npt.ArrayLike) -> tuple[Array, bool]:
    """Validate policy weights and return them as a `P x 24` float64 batch.

    Args:
        weights: `24` weights or a `P x 24` batch (P ≥ 1).

    Returns:
        The `P x 24` copy and whether the input was a single `24` vector.

    Raises:
        ValueError: If the shape is wrong or any weight is NaN or infinite.
    """
    try:
        batch = np.array(weights, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"weights must be numeric, got {weights!r}") from error
    single = batch.ndim == 1
    if single:
        batch = batch[None, :]
    if batch.ndim != 2 or batch.shape[1] != N_WEIGHTS or batch.shape[0] == 0:
        raise ValueError(
            f"weights must have shape ({N_WEIGHTS},) or (P, {N_WEIGHTS}) with P >= 1, "
            f"got shape {np.shape(weights)}"
        )
    bad = ~np.isfinite(batch)
    if bad.any():
        rows, cols = np.nonzero(bad)
        raise ValueError(
            f"weights must be finite, got {batch[rows[0], cols[0]]!r} at index "
            f"{(int(cols[0]),) if single else (int(rows[0]), int(cols[0]))} "
            f"({int(bad.sum())} non-finite entries)"
        )
    return batch, single


def dmp_acceleration(weights: Array, form: DmpForm = "normalized") -> Array:
    """Feed-forward accelerations a(t_k) of a weight batch, a_x = M θ[:12], a_y = M θ[12:].

    Args:
        weights: Validated `P x 24` weights (see :func:`as_weight_batch`).
        form: DMP form, ``"normalized"`` or ``"published"``.

    Returns:
        `T x P x 2` accelerations [m/s²], last axis (x, y).
    """
    size = weights.shape[0]
    # One (T x 12) @ (12 x 2P) product; rows of the weight matrix are (member, axis) pairs.
    product = basis_matrix(form) @ weights.reshape(2 * size, N_BASIS).T
    return product.reshape(N_STEPS, size, 2)
