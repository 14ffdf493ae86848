"""Batched 20 s rollouts of the pendulum policy u = F x + a in a chosen world, and their cost.

Notation: see :mod:`simtune.tasks.pendulum.dynamics` (plant and controller),
:mod:`simtune.tasks.pendulum.policy` (a = DMP), :mod:`simtune.tasks.pendulum.cost` (cost, fall).

One control step k = 0…1999 (t_k = k·10 ms): record the tip, estimate (φ̂, φ̂') from the sensor,
command u_k = F·(φ̂, φ̂', p − p0, p') + a(t_k), hold u_k for 10 ms. The whole closed loop, for both
plant models, runs in the compiled kernel of :mod:`simtune.tasks.pendulum.kernel`; this module
validates the inputs, draws the noise and packs the results.

Seeds: member i of a batch draws its angle noise from ``default_rng(children[i])`` with
``children[i] = SeedSequence(seed, spawn_key=(i,))`` (what ``SeedSequence(seed).spawn(P)`` gives,
without mutating anything); a single `24` rollout is member 0. A sequence of P seeds gives member
i the generator ``default_rng(seed[i])``; a ``Generator`` is split with ``Generator.spawn(P)``;
``None`` uses fresh OS entropy. Seeds only matter when the world has angle noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, overload

import numpy as np
import numpy.typing as npt

from simtune.tasks.pendulum.cost import (
    FALL_PENALTY,
    HOME,
    X_WEIGHT,
    CostForm,
    check_cost_form,
    reference_trajectory,
)
from simtune.tasks.pendulum.dynamics import CONTROL_PERIOD, LQR_GAIN
from simtune.tasks.pendulum.kernel import (
    TRACE_FIELDS,
    plant_parameters,
    sensor_parameters,
    simulate,
)
from simtune.tasks.pendulum.policy import (
    N_BASIS,
    N_STEPS,
    DmpForm,
    as_weight_batch,
    basis_matrix,
    check_dmp_form,
    time_grid,
)
from simtune.tasks.pendulum.worlds import PendulumWorld, WorldName, resolve_world
from simtune.tasks.protocol import Array, check_choice

__all__ = ["ModelKind", "Rollout", "SeedLike", "rollout", "rollout_cost"]

ModelKind = Literal["nonlinear", "linear"]
SeedLike = (
    int
    | np.random.SeedSequence
    | np.random.Generator
    | Sequence[int | np.random.SeedSequence]
    | npt.NDArray[np.integer]
    | None
)


@dataclass(frozen=True, eq=False)
class Rollout:
    """Everything one batched rollout produced (a `24` input is a batch of P = 1).

    Attributes:
        time: `T` sample times t_k [s].
        reference: `T x 2` tip reference (x_d, y_d) [m].
        tip: `P x T x 2` tip positions [m] (frozen after a fall).
        base: `P x T x 2` base positions [m].
        angles: `P x T x 2` true pole angles (φ_x, φ_y) [rad].
        command: `P x T x 2` commanded base accelerations u [m/s²].
        feedforward: `P x T x 2` DMP accelerations a [m/s²].
        cost: `P` costs, fall penalty included (minimize).
        fallen: `P` flags, true if |φ| exceeded the world's fall angle.
        fall_step: `P` index of the first step past the fall angle, −1 if none.
    """

    time: Array
    reference: Array
    tip: Array
    base: Array
    angles: Array
    command: Array
    feedforward: Array
    cost: Array
    fallen: npt.NDArray[np.bool_]
    fall_step: npt.NDArray[np.int64]


@overload
def rollout_cost(
    weights: npt.ArrayLike,
    world: WorldName | PendulumWorld = ...,
    seed: SeedLike = ...,
    *,
    dmp: DmpForm = ...,
    cost: CostForm = ...,
    model: ModelKind = ...,
    return_fallen: Literal[False] = ...,
) -> float | Array: ...


@overload
def rollout_cost(
    weights: npt.ArrayLike,
    world: WorldName | PendulumWorld = ...,
    seed: SeedLike = ...,
    *,
    dmp: DmpForm = ...,
    cost: CostForm = ...,
    model: ModelKind = ...,
    return_fallen: Literal[True],
) -> tuple[float, bool] | tuple[Array, npt.NDArray[np.bool_]]: ...


def rollout_cost(
    weights: npt.ArrayLike,
    world: WorldName | PendulumWorld = "simulator",
    seed: SeedLike = None,
    *,
    dmp: DmpForm = "normalized",
    cost: CostForm = "l1",
    model: ModelKind = "nonlinear",
    return_fallen: bool = False,
) -> float | Array | tuple[float, bool] | tuple[Array, npt.NDArray[np.bool_]]:
    """Tracking cost of one policy (`24`) or a batch (`P x 24`) in one world (lower is better).

    l1 cost: f = Σ_k (1.2 |x_tip − x_d| + |y_tip − y_d|) Δt, plus FALL_PENALTY after a fall.

    Args:
        weights: DMP weights θ, `24` or `P x 24` (θ[:12] for x, θ[12:] for y).
        world: ``"simulator"``, ``"reality"`` or any :class:`PendulumWorld`.
        seed: Angle-noise seed, see the module docstring for how it maps to batch members.
        dmp: ``"normalized"`` (h = 1) or ``"published"`` (h = 12, unnormalized, ×2); the earlier
            names ``"paper"`` and ``"reference"`` are accepted.
        cost: ``"l1"`` (weighted sum of absolute errors) or ``"euclidean"`` (Euclidean norm of
            the weighted error); the earlier names ``"paper"`` and ``"reference"`` are accepted.
        model: ``"nonlinear"`` (RK4) or ``"linear"`` (exact ZOH linearization, no clamp).
        return_fallen: Also return whether each rollout fell (from the same simulation, so the
            flag belongs to exactly this cost and noise draw; no trajectories are kept).

    Returns:
        A float for a `24` input, else `P` float64 costs. With ``return_fallen`` the pair
        (cost, fallen): (float, bool) for a `24` input, else (`P` costs, `P` bools).

    Raises:
        ValueError: For a bad weight shape, non-finite weights or an unknown option.
    """
    batch, single = as_weight_batch(weights)
    result = _simulate(batch, resolve_world(world), seed, dmp, cost, model, record=False)
    if single:
        if return_fallen:
            return float(result.cost[0]), bool(result.fallen[0])
        return float(result.cost[0])
    return (result.cost, result.fallen) if return_fallen else result.cost


def rollout(
    weights: npt.ArrayLike,
    world: WorldName | PendulumWorld = "simulator",
    seed: SeedLike = None,
    *,
    dmp: DmpForm = "normalized",
    cost: CostForm = "l1",
    model: ModelKind = "nonlinear",
) -> Rollout:
    """Simulate like :func:`rollout_cost` and return the trajectories as well as the costs.

    Args:
        weights: DMP weights θ, `24` or `P x 24`.
        world: ``"simulator"``, ``"reality"`` or any :class:`PendulumWorld`.
        seed: Angle-noise seed (see the module docstring).
        dmp: ``"normalized"`` or ``"published"`` DMP form.
        cost: ``"l1"`` or ``"euclidean"`` cost form.
        model: ``"nonlinear"`` or ``"linear"``.

    Returns:
        A :class:`Rollout` with a leading batch axis of size P (1 for a `24` input).

    Raises:
        ValueError: For a bad weight shape, non-finite weights or an unknown option.
    """
    batch, _ = as_weight_batch(weights)
    return _simulate(batch, resolve_world(world), seed, dmp, cost, model, record=True)


def _member_generators(seed: SeedLike, size: int) -> list[np.random.Generator]:
    """One independent generator per batch member (the mapping of the module docstring)."""
    if isinstance(seed, np.random.Generator):
        return seed.spawn(size)
    if isinstance(seed, (Sequence, np.ndarray)) and np.ndim(seed) == 1:
        if len(seed) != size:
            raise ValueError(
                f"a seed sequence needs one seed per rollout ({size}), got {len(seed)}"
            )
        return [np.random.default_rng(member) for member in seed]
    if seed is None:
        parent = np.random.SeedSequence()
    elif isinstance(seed, np.random.SeedSequence):
        parent = seed
    else:
        try:
            parent = np.random.SeedSequence(int(seed))  # type: ignore[arg-type]
        except (TypeError, ValueError) as error:
            raise ValueError(f"seed must be an int, SeedSequence or None, got {seed!r}") from error
    return [
        np.random.default_rng(
            np.random.SeedSequence(
                parent.entropy, spawn_key=(*parent.spawn_key, i), pool_size=parent.pool_size
            )
        )
        for i in range(size)
    ]


def _draw_noise(world: PendulumWorld, seed: SeedLike, size: int) -> Array:
    """`P x T x 2` standard-normal angle noise, member i from its own generator.

    A world without noise gets an empty `P x 0 x 2` array (the kernel then ignores it).
    """
    if world.angle_noise_std == 0.0:
        return np.empty((size, 0, 2))
    noise = np.empty((size, N_STEPS, 2))
    for row, rng in zip(noise, _member_generators(seed, size), strict=True):
        rng.standard_normal(out=row)
    return noise


def _simulate(
    weights: Array,
    world: PendulumWorld,
    seed: SeedLike,
    dmp: DmpForm,
    cost: CostForm,
    model: ModelKind,
    *,
    record: bool,
) -> Rollout:
    """The closed-loop simulation behind :func:`rollout` and :func:`rollout_cost` (one kernel)."""
    dmp = check_dmp_form(dmp)
    cost = check_cost_form(cost)
    check_choice(model, ModelKind, "model")
    size = weights.shape[0]
    shape = (size, N_STEPS, 2) if record else (0, 0, 2)
    trace = np.empty((len(TRACE_FIELDS), *shape))
    running = np.empty(size)
    fallen = np.empty(size, dtype=bool)
    fall_step = np.empty(size, dtype=np.int64)
    reference = reference_trajectory(time_grid())
    simulate(
        np.ascontiguousarray(weights.reshape(size, 2, N_BASIS)),
        basis_matrix(dmp),
        reference,
        _draw_noise(world, seed, size),
        plant_parameters(world, linear=model == "linear"),
        sensor_parameters(world),
        np.array(LQR_GAIN),
        np.array(HOME),
        cost == "l1",
        X_WEIGHT,
        record,
        trace,
        running,
        fallen,
        fall_step,
    )
    return Rollout(
        time=time_grid(),
        reference=reference,
        **dict(zip(TRACE_FIELDS, trace, strict=True)),
        cost=running * CONTROL_PERIOD + FALL_PENALTY * fallen,
        fallen=fallen,
        fall_step=fall_step,
    )
