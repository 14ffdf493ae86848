"""The compiled closed loop: sensing, controller, plant, falls and cost in one numba kernel.

Notation: see :mod:`simtune.tasks.pendulum.dynamics`. Per rollout and axis (axis 0 = x, 1 = y;
the axes interact only through the tip and the fall test), one control step k of length Δt:

Sensing (offset δ, noise σ n_k, delay d, filter coefficient β):
    y_k = φ_k + δ + σ n_k               measured angle (n_k ~ N(0, 1), drawn by the caller)
    ỹ_k = y_{k−d}                       delayed measurement (y_{j<0} = y_0: at rest before t = 0)
    φ̂_k = β φ̂_{k−1} + (1 − β) ỹ_k       filtered angle, φ̂_0 = ỹ_0
    r_k = (ỹ_k − ỹ_{k−1})/Δt            finite-difference rate (or the true rate, delayed)
    φ̂'_k = β φ̂'_{k−1} + (1 − β) r_k     filtered rate, φ̂'_0 = r_0
With ideal sensing (δ = σ = d = β = 0 and the true rate) φ̂ = φ and φ̂' = φ' exactly.

Controller: u_k = F·(φ̂_k, φ̂'_k, p_k, p'_k) + (a_k − F_p p0), a_k = M[k]·w (DMP), held for Δt.

Nonlinear plant over one step with u held:
    ν(s) = u + (ν_0 − u) e^{−s/τ}              (exact first-order actuator lag; ν = u for τ = 0)
    p(s), p'(s)                                 closed form in s for that ν(s)
    φ'' = (g sin φ − ν(s) cos φ)/L_e − c φ'     classical RK4 (Nyström form), `substeps` sub-steps
The first RK4 stage of a sub-step uses sin φ and cos φ of the sub-step's start angle (at the start
of a step the tip needs them anyway); the other three stage angles are that angle plus a small
shift δ, and their sin and cos are the start's rotated by δ (:func:`_rotated`, exact to rounding
for |δ| ≤ 1/8; the library otherwise). The end of every sub-step calls the library, so no rounding
accumulates. Workspace clamp (nonlinear only): after the step a base that crossed a wall is put
back on it and its outward velocity v is removed, which kicks the pole by Δφ' = v cos φ / L_e (an
inelastic stop; a base pushed against a wall stays on it).

Linear plant: the exact ZOH step x ← A_d x + B_d u of x = (φ, φ', p, p') or (φ, φ', p, p', ν),
tip p + ℓ φ, no clamp.

Falls: a rollout whose new |φ| exceeds the fall angle on either axis (or is not finite) keeps its
state from before that step for the rest of the episode; sensing and commands keep running on the
frozen state (they are recorded), and the caller adds the fall penalty.

Layout: the kernel loops over time outside and over the 2 P "lanes" (rollout i, axis a) →
lane 2 i + a inside, one phase (cost, sensing, command, RK4 stage, clamp, fall test) at a time.
The arithmetic loops have no calls or branches, so the compiler vectorizes them, and the library
calls of different lanes overlap in the processor. Every lane's arithmetic is sequential float64
without fastmath: a rollout's result does not depend on its batch and repeats bit for bit on a
machine. The kernel is compiled on first use and cached on disk (see
``docs/pendulum.md``, "Numerics"); without a writable cache directory it is compiled once per
process.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple, TypeVar

import numba
import numpy as np
import numpy.typing as npt

from simtune.tasks.pendulum.dynamics import CONTROL_PERIOD, GRAVITY, linear_plant, zoh_discretize
from simtune.tasks.pendulum.worlds import PendulumWorld
from simtune.tasks.protocol import Array

__all__ = ["TRACE_FIELDS", "Plant", "Sensor", "plant_parameters", "sensor_parameters", "simulate"]

_Function = TypeVar("_Function", bound=Callable[..., Any])

TRACE_FIELDS: tuple[str, ...] = ("tip", "base", "angles", "command", "feedforward")
"""Order of the recorded `P x T x 2` trajectories in the kernel's `5 x P x T x 2` trace."""


class Plant(NamedTuple):
    """Plant, tip and fall parameters of one world, as the kernel reads them.

    Attributes:
        linear: True for the exact ZOH linear model, False for the nonlinear RK4 model.
        period: Control period Δt [s].
        gravity_rate: g/L_e [1/s²].
        inverse_length: 1/L_e [1/m].
        friction_rate: c = ξ/J [1/s].
        substeps: RK4 sub-steps per control step.
        lag: Actuator time constant τ [s]; 0 means ν = u.
        decay: `2 substeps + 1` factors e^{−s/τ} at the RK4 stage times s = j Δt/(2 substeps)
            (all ones without lag, then unused).
        workspace: `2 x 2` walls ((x_min, x_max), (y_min, y_max)) [m], used if ``clamped``.
        clamped: True if the nonlinear model clamps the base to ``workspace``.
        transition: `n x n` A_d of the linear model (`0 x 0` for the nonlinear one).
        input_gain: `n` B_d of the linear model (empty for the nonlinear one).
        tip_length: ℓ [m].
        fall_angle: |φ| beyond which a rollout falls [rad].
    """

    linear: bool
    period: float
    gravity_rate: float
    inverse_length: float
    friction_rate: float
    substeps: int
    lag: float
    decay: Array
    workspace: Array
    clamped: bool
    transition: Array
    input_gain: Array
    tip_length: float
    fall_angle: float


class Sensor(NamedTuple):
    """Angle-sensing parameters of one world (see the module docstring).

    Attributes:
        ideal: True if the controller sees the exact current angle and rate.
        offset: `2` angle offsets δ [rad].
        noise_std: σ [rad]; 0 means the kernel ignores its noise argument.
        delay: d, in control samples.
        beta: EMA coefficient β.
        rate_from_difference: True for the finite-difference rate, False for the true rate.
    """

    ideal: bool
    offset: Array
    noise_std: float
    delay: int
    beta: float
    rate_from_difference: bool


def plant_parameters(world: PendulumWorld, *, linear: bool) -> Plant:
    """The :class:`Plant` tuple of ``world`` for the nonlinear or the linear model."""
    inverse_length = 1.0 / world.equivalent_length
    lag = float(world.actuator_lag)
    stage_times = np.arange(2 * world.substeps + 1) * (CONTROL_PERIOD / world.substeps / 2.0)
    decay = np.exp(-stage_times / lag) if lag > 0 else np.ones(stage_times.size)
    if linear:
        A, B = linear_plant(world.equivalent_length, world.friction_rate, world.actuator_lag)
        transition, input_matrix = zoh_discretize(A, B)
        transition = np.ascontiguousarray(transition)
        input_gain = np.ascontiguousarray(input_matrix[:, 0])
    else:
        transition, input_gain = np.zeros((0, 0)), np.zeros(0)
    clamped = world.workspace is not None and not linear
    return Plant(
        linear=bool(linear),
        period=float(CONTROL_PERIOD),
        gravity_rate=GRAVITY * inverse_length,
        inverse_length=inverse_length,
        friction_rate=float(world.friction_rate),
        substeps=int(world.substeps),
        lag=lag,
        decay=decay,
        workspace=np.array(world.workspace if world.workspace is not None else np.zeros((2, 2))),
        clamped=clamped,
        transition=transition,
        input_gain=input_gain,
        tip_length=float(world.tip_length),
        fall_angle=float(world.fall_angle),
    )


def sensor_parameters(world: PendulumWorld) -> Sensor:
    """The :class:`Sensor` tuple of ``world``."""
    return Sensor(
        ideal=world.ideal_sensing,
        offset=np.array(world.angle_offset, dtype=np.float64),
        noise_std=float(world.angle_noise_std),
        delay=int(world.measurement_delay),
        beta=float(world.angle_filter),
        rate_from_difference=bool(world.rate_from_difference),
    )


# Rows of the `7 x 2P` lane state (the first five are also the linear model's state vector).
_ANGLE, _RATE, _POSITION, _VELOCITY, _ACCELERATION, _SINE, _COSINE = range(7)

_MAX_SHIFT = 0.125
"""Largest stage-angle increment [rad] taken by rotation instead of the library's sin and cos."""
_SIN_SERIES = (-1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800)
"""Taylor coefficients of (sin δ − δ)/δ in powers of δ²."""
_COS_SERIES = (-1 / 2, 1 / 24, -1 / 720, 1 / 40320, -1 / 3628800, 1 / 479001600)
"""Taylor coefficients of cos δ − 1 in powers of δ²."""


def _cached_jit(function: _Function) -> _Function:
    """``numba.njit`` with an on-disk cache, or without one if no cache directory is writable."""
    options = {"fastmath": False, "parallel": False}
    try:
        return numba.njit(cache=True, **options)(function)
    except RuntimeError:  # numba found no writable location (NUMBA_CACHE_DIR, in-tree or user)
        warnings.warn(
            "no writable numba cache directory (set NUMBA_CACHE_DIR): the pendulum kernel is "
            "compiled once per process",
            RuntimeWarning,
            stacklevel=2,
        )
        return numba.njit(cache=False, **options)(function)


@numba.njit
def _tip_cost(
    k: int,
    state: Array,
    linear: bool,
    tip_length: float,
    reference: Array,
    l1_cost: bool,
    x_weight: float,
    tip: Array,
    running: Array,
) -> None:
    """Write the `2P` lane tips and add the cost integrand of sample ``k`` to ``running``."""
    for i in range(running.shape[0]):
        for a in range(2):
            lane = 2 * i + a
            if linear:
                tip[lane] = tip_length * state[_ANGLE, lane] + state[_POSITION, lane]
            else:  # tip = base + ℓ (sin φ_x cos φ_y, sin φ_y cos φ_x)
                swing = tip_length * state[_SINE, lane] * state[_COSINE, lane ^ 1]
                tip[lane] = state[_POSITION, lane] + swing
        error_x = (tip[2 * i] - reference[k, 0]) * x_weight
        error_y = tip[2 * i + 1] - reference[k, 1]
        if l1_cost:
            running[i] += abs(error_x) + abs(error_y)
        else:
            running[i] += math.sqrt(error_x * error_x + error_y * error_y)


@numba.njit
def _sense(
    k: int,
    state: Array,
    noise: Array,
    sensor_offset: Array,
    noise_std: float,
    beta: float,
    rate_from_difference: bool,
    period: float,
    lines: Array,
    previous: Array,
    estimate: Array,
) -> None:
    """Update the `2 x 2P` filtered (angle, rate) estimates at sample ``k`` (non-ideal sensing).

    ``lines`` holds the `2 x (d + 1) x 2P` delay lines of (y, φ'), slot k mod (d + 1) for
    sample k; ``previous`` the `2P` previous delayed measurements of the finite difference.
    """
    depth = lines.shape[1]
    slot, oldest = k % depth, (k + 1) % depth
    for lane in range(state.shape[1]):
        measured = state[_ANGLE, lane] + sensor_offset[lane & 1]
        if noise_std != 0.0:
            measured = measured + noise_std * noise[lane >> 1, k, lane & 1]
        if k == 0:  # the pole rested before t = 0, so the delay line starts full
            lines[0, :, lane] = measured
            lines[1, :, lane] = state[_RATE, lane]
        else:
            lines[0, slot, lane] = measured
            lines[1, slot, lane] = state[_RATE, lane]
        delayed = lines[0, oldest, lane]
        if rate_from_difference:
            raw_rate = (delayed - (delayed if k == 0 else previous[lane])) / period
            previous[lane] = delayed
        else:
            raw_rate = lines[1, oldest, lane]
        if k == 0:
            estimate[0, lane], estimate[1, lane] = delayed, raw_rate
        else:
            estimate[0, lane] = beta * estimate[0, lane] + (1.0 - beta) * delayed
            estimate[1, lane] = beta * estimate[1, lane] + (1.0 - beta) * raw_rate


@numba.njit
def _command(
    k: int,
    weights: Array,
    basis: Array,
    state: Array,
    estimate: Array,
    gains: Array,
    set_point: Array,
    command: Array,
) -> None:
    """u = F·(φ̂, φ̂', p, p') + a − F_p p0 for all lanes; ``command`` gets u in row 0, a in row 1.

    ``weights`` is `12 x 2P` (basis function, lane); a = Σ_j M[k, j] w_j is summed in order of j.
    """
    lanes = state.shape[1]
    command[1, :] = 0.0
    for j in range(basis.shape[1]):
        for lane in range(lanes):
            command[1, lane] += weights[j, lane] * basis[k, j]
    for lane in range(lanes):
        command[0, lane] = (
            gains[0] * estimate[0, lane]
            + gains[1] * estimate[1, lane]
            + gains[2] * state[_POSITION, lane]
            + gains[3] * state[_VELOCITY, lane]
            + command[1, lane]
            - set_point[lane & 1]
        )


@numba.njit
def _record(k: int, tip: Array, state: Array, command: Array, trace: Array) -> None:
    """Store sample ``k`` of the tip, base, angles, command and feedforward of all lanes."""
    for lane in range(state.shape[1]):
        i, a = lane >> 1, lane & 1
        trace[0, i, k, a] = tip[lane]
        trace[1, i, k, a] = state[_POSITION, lane]
        trace[2, i, k, a] = state[_ANGLE, lane]
        trace[3, i, k, a] = command[0, lane]
        trace[4, i, k, a] = command[1, lane]


@numba.njit
def _pole_acceleration(
    gravity: float, drive: float, friction: float, sine: float, cosine: float, rate: float
) -> float:
    """φ'' = (g sin φ − ν cos φ)/L_e − c φ' with gravity = g/L_e and drive = ν/L_e."""
    return gravity * sine - drive * cosine - friction * rate


@numba.njit
def _rotated(sine: float, cosine: float, shift: float) -> tuple[float, float]:
    """sin(φ + δ) and cos(φ + δ) from sine = sin φ, cosine = cos φ and a small shift δ.

    sin(φ + δ) = sin φ + (sin φ (cos δ − 1) + cos φ sin δ), cos(φ + δ) likewise, with the Taylor
    series of sin δ through δ¹¹ and of cos δ − 1 through δ¹²: for |δ| ≤ 1/8 their truncation
    error is below 1e-17, so the result is as exact as the library's sin and cos.
    """
    square = shift * shift
    sin_shift = shift + shift * square * (
        _SIN_SERIES[0]
        + square
        * (
            _SIN_SERIES[1]
            + square * (_SIN_SERIES[2] + square * (_SIN_SERIES[3] + square * _SIN_SERIES[4]))
        )
    )
    cos_shift_minus_one = square * (
        _COS_SERIES[0]
        + square
        * (
            _COS_SERIES[1]
            + square
            * (
                _COS_SERIES[2]
                + square * (_COS_SERIES[3] + square * (_COS_SERIES[4] + square * _COS_SERIES[5]))
            )
        )
    )
    return (
        sine + (sine * cos_shift_minus_one + cosine * sin_shift),
        cosine + (cosine * cos_shift_minus_one - sine * sin_shift),
    )


@numba.njit
def _stage_trigonometry(new: Array, fallen: npt.NDArray[np.bool_], rotation: Array) -> None:
    """sin and cos of the stage angles φ + δ, with φ = new[_ANGLE] and δ = rotation[0].

    Every lane is rotated (:func:`_rotated`; a loop without calls or branches, which the compiler
    vectorizes), then the rare lanes of a rollout still standing with |δ| > 1/8 are redone with
    the library functions.

    Args:
        new: `7 x 2P` state at the start of the sub-step (angle, sine and cosine rows).
        fallen: `P` fall flags.
        rotation: `3 x 2P`: δ in row 0; sin and cos of φ + δ are written to rows 1 and 2.
    """
    lanes = new.shape[1]
    for lane in range(lanes):
        rotation[1, lane], rotation[2, lane] = _rotated(
            new[_SINE, lane], new[_COSINE, lane], rotation[0, lane]
        )
    for lane in range(lanes):
        if not abs(rotation[0, lane]) <= _MAX_SHIFT and not fallen[lane >> 1]:
            angle = new[_ANGLE, lane] + rotation[0, lane]
            rotation[1, lane], rotation[2, lane] = math.sin(angle), math.cos(angle)


@numba.njit
def _nonlinear_step(
    command: Array,
    state: Array,
    fallen: npt.NDArray[np.bool_],
    gravity: float,
    scale: float,
    friction: float,
    substeps: int,
    period: float,
    lag: float,
    decay: Array,
    new: Array,
    stages: Array,
    rotation: Array,
) -> None:
    """One control step of the nonlinear plant for every lane (fallen rollouts are discarded later).

    Nyström RK4 per sub-step of length h: y ← y + h v + h²/6 (k1 + k2 + k3), v ← v + h/6 (k1 +
    2 k2 + 2 k3 + k4), with the stage angles y + h/2 v, y + h/2 v + h²/4 k1 and y + h v + h²/2 k2.
    The stages take sin and cos of their angle by rotating those of y; the end of every sub-step
    takes them from the library, so no rounding error accumulates in them.

    Args:
        command: `2 x 2P` commands (row 0 is u, held over the step) [m/s²].
        state: `7 x 2P` lane state at the start of the step.
        fallen: `P` fall flags; the library functions are not called for fallen rollouts.
        gravity: g/L_e.
        scale: 1/L_e.
        friction: c.
        substeps: RK4 sub-steps.
        period: Δt.
        lag: τ (0: none).
        decay: `2 substeps + 1` factors e^{−s/τ} at the stage times.
        new: `7 x 2P` output state at the end of the step (before the clamp).
        stages: `7 x 2P` work space: ν/L_e at the three stage times of a sub-step, then k1 … k4.
        rotation: `3 x 2P` work space of :func:`_stage_trigonometry`.
    """
    lanes = state.shape[1]
    lagged = lag > 0.0
    h = period / substeps
    new[:] = state
    for j in range(substeps):
        for lane in range(lanes):
            # ν(s)/L_e at the sub-step's start, middle and end: u + (ν_0 − u) e^{−s/τ}, or u.
            drive = command[0, lane] * scale
            excess = (state[_ACCELERATION, lane] - command[0, lane]) * scale
            for stage in range(3):
                stages[stage, lane] = excess * decay[2 * j + stage] + drive if lagged else drive
            stages[3, lane] = _pole_acceleration(
                gravity,
                stages[0, lane],
                friction,
                new[_SINE, lane],
                new[_COSINE, lane],
                new[_RATE, lane],
            )
        for lane in range(lanes):
            rotation[0, lane] = new[_RATE, lane] * (0.5 * h)
        _stage_trigonometry(new, fallen, rotation)
        for lane in range(lanes):
            rate = stages[3, lane] * (0.5 * h) + new[_RATE, lane]
            stages[4, lane] = _pole_acceleration(
                gravity, stages[1, lane], friction, rotation[1, lane], rotation[2, lane], rate
            )
        for lane in range(lanes):
            rotation[0, lane] = stages[3, lane] * (0.25 * h * h) + new[_RATE, lane] * (0.5 * h)
        _stage_trigonometry(new, fallen, rotation)
        for lane in range(lanes):
            rate = stages[4, lane] * (0.5 * h) + new[_RATE, lane]
            stages[5, lane] = _pole_acceleration(
                gravity, stages[1, lane], friction, rotation[1, lane], rotation[2, lane], rate
            )
        for lane in range(lanes):
            rotation[0, lane] = stages[4, lane] * (0.5 * h * h) + new[_RATE, lane] * h
        _stage_trigonometry(new, fallen, rotation)
        for lane in range(lanes):
            rate = stages[5, lane] * h + new[_RATE, lane]
            stages[6, lane] = _pole_acceleration(
                gravity, stages[2, lane], friction, rotation[1, lane], rotation[2, lane], rate
            )
        for lane in range(lanes):
            k1, k2, k3, k4 = stages[3, lane], stages[4, lane], stages[5, lane], stages[6, lane]
            first = k1 + k2 + k3
            second = k2 + k3 + k4 + first
            full = new[_RATE, lane] * h + new[_ANGLE, lane]
            new[_ANGLE, lane] = first * (h * h / 6.0) + full
            new[_RATE, lane] = second * (h / 6.0) + new[_RATE, lane]
        for lane in range(lanes):
            if not fallen[lane >> 1]:
                angle = new[_ANGLE, lane]
                new[_SINE, lane], new[_COSINE, lane] = math.sin(angle), math.cos(angle)
    # Closed-form base motion under ν(s) over the whole step.
    last = decay[2 * substeps]
    for lane in range(lanes):
        u = command[0, lane]
        position = state[_VELOCITY, lane] * period + state[_POSITION, lane]
        new[_POSITION, lane] = position + u * (0.5 * period * period)
        new[_VELOCITY, lane] = u * period + state[_VELOCITY, lane]
        if lagged:
            excess = state[_ACCELERATION, lane] - u
            new[_POSITION, lane] += excess * (lag * (period - lag * (1.0 - last)))
            new[_VELOCITY, lane] += excess * (lag * (1.0 - last))
            new[_ACCELERATION, lane] = u + excess * last


@numba.njit
def _clamp(new: Array, workspace: Array, scale: float) -> None:
    """Put bases that crossed a wall back on it; the lost outward velocity v kicks the pole."""
    for lane in range(new.shape[1]):
        lower, upper = workspace[lane & 1, 0], workspace[lane & 1, 1]
        position, velocity = new[_POSITION, lane], new[_VELOCITY, lane]
        if position > upper or position < lower:
            outward = (position > upper and velocity > 0) or (position < lower and velocity < 0)
            lost = velocity if outward else 0.0
            # Stopping the base from v to 0 is an impulse −v in ν, so φ' gains v cos φ / L_e.
            new[_RATE, lane] += lost * new[_COSINE, lane] * scale
            new[_VELOCITY, lane] = velocity - lost
            new[_POSITION, lane] = min(max(position, lower), upper)


@numba.njit
def _linear_step(
    command: Array, state: Array, transition: Array, input_gain: Array, new: Array
) -> None:
    """One exact ZOH step x ← A_d x + B_d u of every lane (the first n rows of the state)."""
    size = transition.shape[0]
    new[:] = state
    for lane in range(state.shape[1]):
        for row in range(size):
            total = 0.0
            for column in range(size):
                total += transition[row, column] * state[column, lane]
            new[row, lane] = total + input_gain[row] * command[0, lane]


@numba.njit
def _commit(
    k: int,
    new: Array,
    fall_angle: float,
    state: Array,
    fallen: npt.NDArray[np.bool_],
    fall_step: npt.NDArray[np.int64],
) -> None:
    """Accept the new state of rollouts inside the fall angle; freeze the others as fallen."""
    for i in range(fallen.shape[0]):
        if fallen[i]:
            continue
        x, y = 2 * i, 2 * i + 1
        if abs(new[_ANGLE, x]) <= fall_angle and abs(new[_ANGLE, y]) <= fall_angle:
            for row in range(new.shape[0]):
                state[row, x], state[row, y] = new[row, x], new[row, y]
        else:  # also for a non-finite angle
            fallen[i] = True
            fall_step[i] = k + 1


@_cached_jit
def simulate(
    weights: Array,
    basis: Array,
    reference: Array,
    noise: Array,
    plant: Plant,
    sensor: Sensor,
    gains: Array,
    home: Array,
    l1_cost: bool,
    x_weight: float,
    record: bool,
    trace: Array,
    running: Array,
    fallen: npt.NDArray[np.bool_],
    fall_step: npt.NDArray[np.int64],
) -> None:
    """Run `P` closed-loop episodes of `T` control steps and write their results in place.

    Args:
        weights: `P x 2 x 12` DMP weights per rollout and axis.
        basis: `T x 12` DMP basis matrix M (a_k = M[k]·w).
        reference: `T x 2` tip reference [m].
        noise: `P x T x 2` standard-normal angle noise (any `P x 0 x 2` if σ = 0).
        plant: Plant parameters (:func:`plant_parameters`).
        sensor: Sensor parameters (:func:`sensor_parameters`).
        gains: `4` controller gains F.
        home: `2` set point p0 [m], also the initial base position.
        l1_cost: True for Σ (w_x |e_x| + |e_y|), False for Σ √((w_x e_x)² + e_y²).
        x_weight: w_x, the weight of the x error.
        record: True to fill ``trace``.
        trace: `5 x P x T x 2` output trajectories in the order of :data:`TRACE_FIELDS`
            (any `5 x 0 x 0 x 2` if not recording).
        running: `P` output: Σ_k of the error integrand (times Δt gives the cost without penalty).
        fallen: `P` output fall flags.
        fall_step: `P` output index of the first step past the fall angle, −1 if none.
    """
    size = weights.shape[0]
    lanes = 2 * size
    lane_weights = np.empty((weights.shape[2], lanes))  # `12 x 2P`, contiguous along the lanes
    for lane in range(lanes):
        lane_weights[:, lane] = weights[lane >> 1, lane & 1]
    # Array fields are taken out of the tuples once: reading them in a loop costs reference counts.
    decay, workspace = plant.decay, plant.workspace
    transition, input_gain = plant.transition, plant.input_gain
    sensor_offset = sensor.offset
    set_point = gains[2] * home  # u = F·(φ̂, φ̂', p, p') + (a − F_p p0)
    state = np.zeros((7, lanes))
    for lane in range(lanes):
        state[_POSITION, lane] = home[lane & 1]
        state[_COSINE, lane] = 1.0
    new, stages, rotation = np.empty((7, lanes)), np.empty((7, lanes)), np.empty((3, lanes))
    command, tip, estimate = np.empty((2, lanes)), np.empty(lanes), np.empty((2, lanes))
    lines, previous = np.empty((2, sensor.delay + 1, lanes)), np.empty(lanes)
    running[:] = 0.0
    fallen[:] = False
    fall_step[:] = -1
    for k in range(basis.shape[0]):
        _tip_cost(
            k, state, plant.linear, plant.tip_length, reference, l1_cost, x_weight, tip, running
        )
        if sensor.ideal:
            estimate[0] = state[_ANGLE]
            estimate[1] = state[_RATE]
        else:
            _sense(
                k,
                state,
                noise,
                sensor_offset,
                sensor.noise_std,
                sensor.beta,
                sensor.rate_from_difference,
                plant.period,
                lines,
                previous,
                estimate,
            )
        _command(k, lane_weights, basis, state, estimate, gains, set_point, command)
        if record:
            _record(k, tip, state, command, trace)
        if plant.linear:
            _linear_step(command, state, transition, input_gain, new)
        else:
            _nonlinear_step(
                command,
                state,
                fallen,
                plant.gravity_rate,
                plant.inverse_length,
                plant.friction_rate,
                plant.substeps,
                plant.period,
                plant.lag,
                decay,
                new,
                stages,
                rotation,
            )
            if plant.clamped:
                _clamp(new, workspace, plant.inverse_length)
        _commit(k, new, plant.fall_angle, state, fallen, fall_step)
