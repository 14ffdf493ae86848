"""Tests of the pendulum-on-robot task: LQR, DMP, worlds, rollouts, seeds, kernel and boxes."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numba
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.optimize
import scipy.sparse

import simtune
from simtune.tasks.pendulum import (
    FALL_PENALTY,
    HOME,
    LQR_GAIN,
    PUBLISHED_SAFE_BOX,
    PUBLISHED_SEARCH_BOX,
    REALITY,
    SAFE_BOX,
    SEARCH_BOX,
    SIMULATOR,
    PendulumWorld,
    basis_matrix,
    check_cost_form,
    check_dmp_form,
    kernel,
    linear_plant,
    lqr_gain,
    reference_trajectory,
    resolve_world,
    rollout,
    rollout_cost,
    time_grid,
    tip_position,
    tracking_cost,
    zoh_discretize,
)
from simtune.tasks.pendulum.cost import step_cost
from simtune.tasks.pendulum.task import PendulumTask, search_box

PUBLISHED_GAIN = np.array([45.4168524, 11.9243613, 3.16227766, 5.74072409])
DT = 0.01
OMEGA = 2 * np.pi / 20
NOISELESS_REALITY = dataclasses.replace(REALITY, angle_noise_std=0.0, angle_offset=(0.0, 0.0))


DMP_FORMS = ("normalized", "published")
COST_FORMS = ("l1", "euclidean")


def _weights(scale: float, size: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, size=(size, 24))


# --- LQR and linearization --------------------------------------------------------------------


def test_lqr_gain_reproduces_the_published_gain_to_six_digits() -> None:
    np.testing.assert_allclose(lqr_gain(), PUBLISHED_GAIN, rtol=1e-6)
    np.testing.assert_allclose(lqr_gain(L_e=0.6317503), PUBLISHED_GAIN, rtol=1e-7)
    np.testing.assert_array_equal(LQR_GAIN, PUBLISHED_GAIN)


def test_lqr_gain_position_term_is_sqrt_q_for_any_length_and_stabilizes() -> None:
    for length in (0.463, 0.62775, 0.8):
        gain = lqr_gain(L_e=length)
        assert gain[2] == pytest.approx(np.sqrt(10.0), rel=1e-9)
        A, B = linear_plant(length)
        assert np.all(np.linalg.eigvals(A + B @ gain[None, :]).real < 0)
    # The published closed loop: −7.52, −1.06, −2.28 ± 0.99j.
    A, B = linear_plant(0.63175)
    poles = np.sort_complex(np.linalg.eigvals(A + B @ PUBLISHED_GAIN[None, :]))
    np.testing.assert_allclose(poles, [-7.52, -2.28 - 0.99j, -2.28 + 0.99j, -1.06], atol=0.01)


def test_lqr_gain_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="-1"):
        lqr_gain(L_e=-1.0)
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        lqr_gain(Q=np.eye(3))


def test_zoh_discretization_matches_the_integral_definition() -> None:
    A, B = linear_plant(0.62775, friction_rate=0.1, actuator_lag=0.03)
    Ad, Bd = zoh_discretize(A, B, DT)
    integral, _ = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(A * s) @ B, 0.0, DT)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(A * DT), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd, integral, rtol=1e-9, atol=1e-14)


# --- DMP ---------------------------------------------------------------------------------------


def test_dmp_bases_normalized_and_published_forms() -> None:
    t = time_grid()
    centres = 2 * np.pi * np.arange(12) / 12
    psi_1 = np.exp(np.cos(OMEGA * t[:, None] - centres) - 1)
    psi_12 = np.exp(12 * (np.cos(OMEGA * t[:, None] - centres) - 1))
    np.testing.assert_allclose(basis_matrix("normalized"), psi_1 / psi_1.sum(1, keepdims=True))
    np.testing.assert_allclose(basis_matrix("published"), 2 * psi_12)
    assert basis_matrix("normalized").shape == (2000, 12)
    assert not basis_matrix("normalized").flags.writeable
    # Constant weights: the normalized DMP returns the weight, the published one does not.
    constant = rollout(np.full(24, 0.1), NOISELESS_REALITY, dmp="normalized").feedforward
    np.testing.assert_allclose(constant, 0.1, rtol=1e-12)
    published = rollout(np.full(24, 0.1), NOISELESS_REALITY, dmp="published").feedforward
    np.testing.assert_allclose(published[0, :, 0], 0.2 * psi_12.sum(1), rtol=1e-12)
    assert rollout_cost(np.full(24, 0.1), dmp="published") != pytest.approx(
        rollout_cost(np.full(24, 0.1), dmp="normalized"), abs=1e-3
    )


def test_first_twelve_weights_drive_x_and_last_twelve_drive_y() -> None:
    x_only = np.r_[np.full(12, 0.2), np.zeros(12)]
    result = rollout(x_only, "simulator")
    assert np.abs(result.base[0, :, 0] - HOME[0]).max() > 0.01
    np.testing.assert_array_equal(result.base[0, :, 1], 0.0)
    # a_x ≡ 0.2 > 0 drives the base to the static equilibrium p − p0 = −a/F_p.
    assert result.base[0, -1, 0] - HOME[0] == pytest.approx(-0.2 / np.sqrt(10), rel=1e-3)


# --- Cost and zero weights ---------------------------------------------------------------------


def _zero_weight_paper_cost() -> float:
    t = np.arange(2000) * DT
    return (
        float(
            np.sum(1.2 * np.abs(0.2 * np.sin(OMEGA * t) * np.cos(OMEGA * t)))
            + np.sum(np.abs(0.12 * np.sin(OMEGA * t)))
        )
        * DT
    )


@pytest.mark.parametrize("world", [SIMULATOR, NOISELESS_REALITY], ids=["simulator", "reality"])
@pytest.mark.parametrize("model", ["nonlinear", "linear"])
def test_zero_weights_cost_3_0558_in_both_worlds(world: PendulumWorld, model: str) -> None:
    cost = rollout_cost(np.zeros(24), world, model=model)
    assert isinstance(cost, float)
    assert cost == pytest.approx(_zero_weight_paper_cost(), abs=1e-9)
    assert cost == pytest.approx(0.24 * 20 * 2 / np.pi, abs=1e-4)
    assert round(cost, 4) == 3.0558


def test_sensor_offsets_shift_the_equilibrium_by_the_lqr_ratio() -> None:
    offset = (0.002, -0.001)
    world = dataclasses.replace(
        SIMULATOR,
        angle_offset=offset,
        measurement_delay=2,
        angle_filter=0.5,
        rate_from_difference=True,
    )
    result = rollout(np.zeros(24), world)
    # The pole rested before t = 0: delay line and filters start at the first (offset) reading.
    np.testing.assert_allclose(result.command[0, 0], LQR_GAIN[0] * np.asarray(offset), rtol=1e-14)
    # At rest u = 0 = F_φ δ + F_p (p − p0), so p − p0 = −F_φ δ / F_p.
    expected = HOME - LQR_GAIN[0] / LQR_GAIN[2] * np.asarray(offset)
    np.testing.assert_allclose(result.base[0, -1], expected, rtol=1e-4)
    assert rollout_cost(np.zeros(24), world) != pytest.approx(3.0558, abs=1e-3)


def test_euclidean_cost_is_the_euclidean_norm_of_the_weighted_error() -> None:
    weights = _weights(0.3, 3, seed=4)
    result = rollout(weights, "simulator", cost="euclidean")
    error = (result.tip - result.reference[None]) * np.array([1.2, 1.0])
    np.testing.assert_allclose(result.cost, np.sqrt((error**2).sum(-1)).sum(1) * DT, rtol=1e-12)
    l1 = rollout_cost(weights, "simulator", cost="l1")
    assert np.all(result.cost < l1)
    np.testing.assert_allclose(
        l1, tracking_cost(result.tip.transpose(1, 0, 2), result.reference), rtol=1e-12
    )


def test_recorded_tip_follows_the_published_kinematics() -> None:
    result = rollout(_weights(0.4, 2, seed=6), "reality", seed=1)
    np.testing.assert_allclose(result.tip, tip_position(result.base, result.angles, 0.743))
    np.testing.assert_allclose(
        result.tip[..., 0],
        result.base[..., 0] + 0.743 * np.sin(result.angles[..., 0]) * np.cos(result.angles[..., 1]),
    )
    np.testing.assert_allclose(result.reference, reference_trajectory(result.time))
    np.testing.assert_allclose(result.reference[500], [0.5, 0.12])


# --- Nonlinear model against the linear oracle -------------------------------------------------


def test_small_angle_nonlinear_response_matches_an_independent_zoh_closed_loop() -> None:
    weights = _weights(1e-3, 2, seed=1)
    result = rollout(weights, "simulator")
    length = SIMULATOR.equivalent_length
    A = np.array([[0, 1, 0, 0], [9.81 / length, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0.0]])
    B = np.array([0, -1 / length, 0, 1.0])
    block = scipy.linalg.expm(np.block([[A, B[:, None]], [np.zeros((1, 5))]]) * DT)
    Ad, Bd = block[:4, :4], block[:4, 4]
    feedforward = basis_matrix("normalized") @ weights.reshape(2, 2, 12).transpose(0, 2, 1)
    steps = 300
    for member, axis in itertools.product(range(2), range(2)):
        state = np.zeros(4)
        angles, base = np.empty(steps), np.empty(steps)
        for k in range(steps):
            angles[k], base[k] = state[0], state[2]
            state = Ad @ state + Bd * (PUBLISHED_GAIN @ state + feedforward[member, k, axis])
        scale = np.abs(base).max()
        assert scale > 1e-6
        np.testing.assert_allclose(result.angles[member, :steps, axis], angles, atol=1e-7 * scale)
        np.testing.assert_allclose(
            result.base[member, :steps, axis] - HOME[axis], base, atol=1e-7 * scale
        )


def test_linear_model_option_agrees_with_the_nonlinear_model_for_small_weights() -> None:
    weights = _weights(1e-3, 3, seed=2)
    for world in (SIMULATOR, dataclasses.replace(NOISELESS_REALITY, workspace=None)):
        nonlinear = rollout(weights, world)
        linear = rollout(weights, world, model="linear")
        response = np.abs(nonlinear.base - HOME).max()
        np.testing.assert_allclose(nonlinear.base, linear.base, atol=1e-6 * response)
        np.testing.assert_allclose(nonlinear.angles, linear.angles, atol=1e-6 * response)


# --- Batching and seeds ------------------------------------------------------------------------


def test_batched_rollout_equals_single_rollouts_without_noise() -> None:
    weights = _weights(0.4, 4, seed=3)
    batch = rollout_cost(weights, NOISELESS_REALITY)
    singles = [rollout_cost(w, NOISELESS_REALITY) for w in weights]
    np.testing.assert_allclose(batch, singles, rtol=1e-13)


def test_batch_member_i_uses_the_spawned_seed_i() -> None:
    weights = _weights(0.4, 3, seed=5)
    batch = rollout_cost(weights, "reality", seed=7)
    # Member i draws from SeedSequence(seed, spawn_key=(i,)); a single rollout is member 0.
    member_2 = rollout_cost(weights[2], "reality", seed=[np.random.SeedSequence(7, spawn_key=(2,))])
    # (Bitwise equal, in fact: see test_a_rollout_is_bitwise_independent_of_its_batch.)
    assert member_2 == pytest.approx(batch[2], rel=1e-12)
    assert rollout_cost(weights[0], "reality", seed=7) == pytest.approx(batch[0], rel=1e-12)
    # A list of seeds gives member i the generator default_rng(seed[i]).
    listed = rollout_cost(weights, "reality", seed=[11, 12, 13])
    assert listed[1] == pytest.approx(rollout_cost(weights[1], "reality", seed=[12]), rel=1e-12)


def test_noise_is_independent_across_the_batch_and_repeats_with_the_seed() -> None:
    same = np.tile(_weights(0.3, 1, seed=8), (3, 1))
    first = rollout_cost(same, "reality", seed=21)
    np.testing.assert_array_equal(first, rollout_cost(same, "reality", seed=21))
    assert len(set(first.tolist())) == 3
    assert not np.array_equal(first, rollout_cost(same, "reality", seed=22))
    assert not np.array_equal(rollout_cost(same, "reality"), rollout_cost(same, "reality"))
    from_generator = rollout_cost(same, "reality", seed=np.random.default_rng(3))
    np.testing.assert_array_equal(
        from_generator, rollout_cost(same, "reality", seed=np.random.default_rng(3))
    )
    # The simulator has no noise, so the seed does not matter there.
    assert rollout_cost(same[0], "simulator", seed=1) == rollout_cost(same[0], "simulator")


def test_seed_sequence_length_must_match_the_batch() -> None:
    with pytest.raises(ValueError, match="one seed per rollout"):
        rollout_cost(np.zeros((2, 24)), "reality", seed=[1, 2, 3])
    with pytest.raises(ValueError, match="seed"):
        rollout_cost(np.zeros(24), "reality", seed="abc")


# --- Worlds ------------------------------------------------------------------------------------


def test_reality_differs_from_the_simulator_and_each_effect_matters() -> None:
    weights = _weights(0.4, 1, seed=9)[0]
    simulator = rollout_cost(weights, "simulator")
    assert abs(rollout_cost(weights, "reality", seed=0) - simulator) > 0.01
    effects = {
        "equivalent_length": {"equivalent_length": REALITY.equivalent_length},
        "friction": {"friction": REALITY.friction},
        "angle_offset": {"angle_offset": REALITY.angle_offset},
        "angle_noise_std": {"angle_noise_std": REALITY.angle_noise_std},
        "measurement_delay": {"measurement_delay": REALITY.measurement_delay},
        "angle_filter": {"angle_filter": REALITY.angle_filter, "rate_from_difference": True},
        "actuator_lag": {"actuator_lag": REALITY.actuator_lag},
    }
    for name, change in effects.items():
        changed = rollout_cost(weights, dataclasses.replace(SIMULATOR, **change), seed=0)
        assert abs(changed - simulator) > 1e-6, name


def test_workspace_clamp_keeps_the_base_inside_and_a_pinned_pole_falls() -> None:
    # a ≡ −1 m/s² asks for a base 0.32 m beyond home: outside the reality box in x.
    result = rollout(np.full(24, -1.0), NOISELESS_REALITY)
    (x_min, x_max), (y_min, y_max) = REALITY.workspace
    assert np.all((result.base[..., 0] >= x_min) & (result.base[..., 0] <= x_max))
    assert np.all((result.base[..., 1] >= y_min) & (result.base[..., 1] <= y_max))
    assert result.base[0, :, 0].max() == pytest.approx(x_max)
    assert result.fallen[0]
    free = rollout(np.full(24, -1.0), "simulator")
    assert not free.fallen[0]
    assert free.base[0, -1, 0] == pytest.approx(0.5 + 1 / np.sqrt(10), rel=1e-3)


def test_worlds_are_frozen_replaceable_and_validated() -> None:
    assert resolve_world("reality") is REALITY
    assert resolve_world("simulator") is SIMULATOR
    custom = dataclasses.replace(REALITY, friction=0.0, measurement_delay=1)
    assert resolve_world(custom) is custom
    with pytest.raises(dataclasses.FrozenInstanceError):
        REALITY.friction = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="moon"):
        resolve_world("moon")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"-0\.1"):
        dataclasses.replace(REALITY, friction=-0.1)
    with pytest.raises(ValueError, match=r"1\.5"):
        dataclasses.replace(REALITY, angle_filter=1.5)
    with pytest.raises(ValueError, match="workspace"):
        dataclasses.replace(REALITY, workspace=((0.6, 0.7), (-0.35, 0.35)))
    assert REALITY.equivalent_length == 0.62775
    assert SIMULATOR.equivalent_length == 0.63175
    assert SIMULATOR.ideal_sensing and not REALITY.ideal_sensing


# --- Falls, stability and the search box -------------------------------------------------------


def test_a_falling_pole_gives_a_finite_large_cost() -> None:
    weights = np.array([np.full(24, 50.0), np.full(24, -1e6), np.full(24, 1e300)])
    for world in ("simulator", "reality"):
        result = rollout(weights, world, seed=0)
        assert result.fallen.all()
        assert np.all(np.isfinite(result.cost))
        assert np.all(result.cost > FALL_PENALTY)
        assert np.all(np.isfinite(result.tip))
        assert np.all(np.abs(result.angles) <= resolve_world(world).fall_angle)
        assert np.all(result.fall_step >= 1)


def _box_samples(box: tuple[np.ndarray, np.ndarray], seed: int) -> np.ndarray:
    lower, upper = box
    rng = np.random.default_rng(seed)
    # Per-axis corner patterns: constant (the worst case), half-split, alternating, random.
    patterns = [np.ones(12), -np.ones(12), np.r_[np.ones(6), -np.ones(6)], (-1.0) ** np.arange(12)]
    patterns += list(rng.choice([-1.0, 1.0], size=(28, 12)))
    signs = np.array([np.r_[p, q] for p, q in zip(patterns, patterns[::-1], strict=True)])
    corners = np.where(signs > 0, upper, lower)
    interior = rng.uniform(lower, upper, size=(32, 24))
    return np.r_[corners, interior]


@pytest.mark.parametrize(
    ("box", "dmp"), [(SAFE_BOX, "normalized"), (PUBLISHED_SAFE_BOX, "published")]
)
def test_closed_loop_is_stable_across_the_safe_box(
    box: tuple[np.ndarray, np.ndarray], dmp: str
) -> None:
    lower, upper = box
    assert lower.shape == upper.shape == (24,)
    assert np.all(lower < 0) and np.all(upper > 0)
    samples = _box_samples(box, seed=10)
    for world in ("simulator", "reality"):
        result = rollout(samples, world, seed=3, dmp=dmp)
        assert not result.fallen.any(), world
        assert np.abs(result.angles).max() < 0.1
    # Just outside the normalized box the constant pattern pins the base on the x wall in reality.
    if dmp == "normalized":
        outside = np.r_[np.full(12, 1.5 * upper[0]), np.zeros(12)]
        assert rollout(outside, "reality", seed=3).fallen[0]


# --- Search box: the tuned optima, the unsafe part and the optimizer's path -------------------


def _linear_program_optimum(world: PendulumWorld, bound: float) -> tuple[np.ndarray, float]:
    """θ minimizing the l1 cost of the exact linear model within ±bound, and that cost.

    The linear model's tip is affine in θ and the axes are independent, so each axis is the LP
    min Σ_k w t_k Δt s.t. −t ≤ G θ + b ≤ t, |θ| ≤ bound (G from unit-weight rollouts).
    """
    zero = rollout(np.zeros(24), world, model="linear")
    unit = rollout(np.eye(24), world, model="linear")
    theta, floor = np.zeros(24), 0.0
    for axis, weight in ((0, 1.2), (1, 1.0)):
        columns = slice(12 * axis, 12 * axis + 12)
        gain = scipy.sparse.csr_matrix((unit.tip[columns, :, axis] - zero.tip[0, :, axis]).T)
        offset = zero.tip[0, :, axis] - zero.reference[:, axis]
        identity = scipy.sparse.identity(offset.size, format="csr")
        result = scipy.optimize.linprog(
            np.r_[np.zeros(12), np.full(offset.size, weight * DT)],
            A_ub=scipy.sparse.bmat([[gain, -identity], [-gain, -identity]], format="csr"),
            b_ub=np.r_[-offset, offset],
            bounds=[(-bound, bound)] * 12 + [(0.0, None)] * offset.size,
            method="highs",
        )
        assert result.status == 0, result.message
        theta[columns] = result.x[:12]
        floor += result.fun
    return theta, floor


def test_search_box_contains_the_optima_of_both_worlds_and_they_are_stable() -> None:
    lower, upper = SEARCH_BOX
    np.testing.assert_array_equal(upper, 5.0)
    np.testing.assert_array_equal(lower, -5.0)
    assert np.all(SAFE_BOX[1] < upper)
    # The published DMP's safe box already holds near-perfect tracking, so it is searched as is.
    assert PUBLISHED_SEARCH_BOX is PUBLISHED_SAFE_BOX
    noiseless = dataclasses.replace(REALITY, angle_noise_std=0.0)
    sim_optimum, sim_floor = _linear_program_optimum(SIMULATOR, 5.0)
    real_optimum, real_floor = _linear_program_optimum(noiseless, 5.0)
    assert sim_floor == pytest.approx(0.0942, abs=5e-4)
    assert real_floor == pytest.approx(0.0923, abs=5e-4)
    # The weights are large (far outside SAFE_BOX) with a near-zero mean.
    for optimum in (sim_optimum, real_optimum):
        assert np.abs(optimum).max() == pytest.approx(5.0)
        assert abs(optimum[:12].mean()) < 0.1 and abs(optimum[12:].mean()) < 0.1
    # Nonlinear costs: each optimum is as good in its own world, and transfers at ≈ 0.78.
    assert rollout_cost(sim_optimum, "simulator") < 0.095
    assert rollout_cost(real_optimum, "simulator") == pytest.approx(0.778, abs=0.01)
    noisy = rollout(np.stack([sim_optimum, real_optimum]), "reality", seed=0)
    assert noisy.cost[1] < 0.105
    assert noisy.cost[0] == pytest.approx(0.79, abs=0.01)
    # Stable in both worlds: small angles and the base well inside the reality workspace.
    for world in ("simulator", "reality"):
        result = rollout(np.repeat([sim_optimum, real_optimum], 4, axis=0), world, seed=5)
        assert not result.fallen.any(), world
        assert np.abs(result.angles).max() < 0.02
    (x_min, x_max), (y_min, y_max) = REALITY.workspace
    base = result.base
    clearance = min(
        (base[..., 0] - x_min).min(),
        (x_max - base[..., 0]).min(),
        (base[..., 1] - y_min).min(),
        (y_max - base[..., 1]).min(),
    )
    assert clearance > 0.07


def test_the_constant_push_inside_the_search_box_falls_in_reality_at_a_finite_cost() -> None:
    pushes = np.array([np.r_[np.full(12, b), np.zeros(12)] for b in (0.7, -0.7, 2.0, 5.0)])
    pushes = np.r_[pushes, [np.r_[np.zeros(12), np.full(12, 1.5)], np.full(24, -5.0)]]
    assert np.all((pushes >= SEARCH_BOX[0]) & (pushes <= SEARCH_BOX[1]))
    costs, fallen = rollout_cost(pushes, "reality", seed=1, return_fallen=True)
    assert fallen.all()
    assert np.all(np.isfinite(costs)) and np.all(costs > FALL_PENALTY + 10) and np.all(costs < 40)
    # The simulator has no walls: the same pushes only move the base.
    assert not rollout_cost(pushes, "simulator", return_fallen=True)[1].any()


@pytest.mark.parametrize("seed", [0, 1])
def test_hci_gibo_in_the_search_box_never_drops_the_pole(seed: int) -> None:
    optimizer = simtune.HCIGIBO(
        np.zeros(24),
        bounds=SEARCH_BOX,
        lengthscale=0.5477,
        outputscale=4.0,
        noise=0.01,
        eta=0.2,
        delta=0.15,
        direction="minimize",
        seed=seed,
    )
    noise_seeds = np.random.default_rng([seed, 7])
    evaluated: list[tuple[np.ndarray, int, bool]] = []

    def reality(theta: np.ndarray) -> float:
        noise_seed = int(noise_seeds.integers(2**31))
        cost, fell = rollout_cost(theta, "reality", seed=noise_seed, return_fallen=True)
        evaluated.append((np.array(theta), noise_seed, fell))
        return cost

    result = simtune.optimize(optimizer, reality, budget=36)
    assert result.n_real == len(evaluated) == 36
    assert not any(fell for _, _, fell in evaluated)
    # Re-simulated with the recording rollout and the same noise (member 0 of each seed).
    thetas = np.array([theta for theta, _, _ in evaluated])
    members = [np.random.SeedSequence(s, spawn_key=(0,)) for _, s, _ in evaluated]
    replay = rollout(thetas, "reality", seed=members)
    assert not replay.fallen.any()
    np.testing.assert_allclose(replay.cost, [e.value for e in result.history], rtol=1e-12)
    # Every query lies within δ = 0.15 of the incumbent of its update (θ* itself, or the box).
    starts = {u.index: u.theta for u in optimizer.updates}
    for evaluation in result.history:
        assert np.abs(evaluation.theta - starts[evaluation.update]).max() <= 0.15 + 1e-12


# --- The compiled kernel against the numpy implementation it replaced --------------------------

_ORACLE = Path(__file__).with_name("pendulum_oracle.npz")
_LAGGED_SIMULATOR = dataclasses.replace(
    SIMULATOR,
    friction=0.01,
    angle_offset=(0.002, -0.001),
    angle_noise_std=1e-3,
    measurement_delay=1,
    angle_filter=0.3,
    actuator_lag=0.01,
    substeps=3,
)
_FAST_REALITY = dataclasses.replace(REALITY, actuator_lag=0.0, substeps=1, measurement_delay=0)
# (label, world, seed, dmp, cost, model); the columns of the oracle's `cost`, `fallen`, `fall_step`.
# The labels are stored in the oracle file and use the forms' earlier names (paper = normalized DMP
# or l1 cost, reference = published DMP or euclidean cost).
_ORACLE_CASES = [
    ("simulator paper paper", SIMULATOR, None, "normalized", "l1", "nonlinear"),
    ("simulator reference-dmp", SIMULATOR, None, "published", "l1", "nonlinear"),
    ("simulator reference-cost", SIMULATOR, None, "normalized", "euclidean", "nonlinear"),
    ("reality seed 0", REALITY, 0, "normalized", "l1", "nonlinear"),
    ("reality seed 1 reference both", REALITY, 1, "published", "euclidean", "nonlinear"),
    ("lagged simulator seed 2", _LAGGED_SIMULATOR, 2, "normalized", "l1", "nonlinear"),
    ("fast reality seed 3", _FAST_REALITY, 3, "normalized", "euclidean", "nonlinear"),
    ("linear simulator", SIMULATOR, None, "normalized", "l1", "linear"),
    ("linear reality seed 4", REALITY, 4, "normalized", "euclidean", "linear"),
]


def test_kernel_reproduces_the_numpy_implementation() -> None:
    """Costs, fall flags and fall steps of 46 policies in 9 settings, from the pre-numba code.

    The policies are 12 uniform in SAFE_BOX, 12 uniform in ±5, 8 zero-mean ±2–5 patterns, 8
    constant pushes, 4 huge (50, −1e6, 1e300, 20) and 2 tiny ones; about half of them fall in
    reality. The numbers were written by the per-step numpy implementation this kernel replaced.
    """
    oracle = np.load(_ORACLE)
    assert oracle["labels"].tolist() == [case[0] for case in _ORACLE_CASES]
    weights = oracle["weights"]
    assert oracle["fallen"].any() and not oracle["fallen"].all()
    for column, (label, world, seed, dmp, cost, model) in enumerate(_ORACLE_CASES):
        result = rollout(weights, world, seed=seed, dmp=dmp, cost=cost, model=model)
        np.testing.assert_allclose(result.cost, oracle["cost"][:, column], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(result.fallen, oracle["fallen"][:, column], label)
        np.testing.assert_array_equal(result.fall_step, oracle["fall_step"][:, column], label)
        costs, fallen = rollout_cost(
            weights, world, seed=seed, dmp=dmp, cost=cost, model=model, return_fallen=True
        )
        np.testing.assert_array_equal(costs, result.cost)
        np.testing.assert_array_equal(fallen, result.fallen)


def test_rollout_cost_returns_the_fall_flags_of_the_same_simulation() -> None:
    weights = np.array([np.zeros(24), np.r_[np.full(12, 1.0), np.zeros(12)]])
    cost, fell = rollout_cost(weights[1], "reality", seed=3, return_fallen=True)
    assert isinstance(cost, float) and isinstance(fell, bool) and fell
    assert cost == rollout_cost(weights[1], "reality", seed=3)
    costs, fallen = rollout_cost(weights, "reality", seed=3, return_fallen=True)
    assert costs.shape == fallen.shape == (2,) and fallen.dtype == bool
    np.testing.assert_array_equal(fallen, [False, True])
    np.testing.assert_array_equal(fallen, rollout(weights, "reality", seed=3).fallen)


def test_a_rollout_is_bitwise_independent_of_its_batch() -> None:
    weights = _weights(0.5, 5, seed=13)
    members = [np.random.SeedSequence(21, spawn_key=(i,)) for i in range(5)]
    batch = rollout_cost(weights, "reality", seed=21)
    singles = [
        rollout_cost(w, "reality", seed=[member])
        for w, member in zip(weights, members, strict=True)
    ]
    np.testing.assert_array_equal(batch, singles)
    np.testing.assert_array_equal(
        rollout_cost(weights[::-1], "reality", seed=members[::-1]), singles[::-1]
    )


def test_stage_rotation_is_as_exact_as_the_library() -> None:
    rng = np.random.default_rng(14)
    angles = rng.uniform(-0.6, 0.6, 2000)
    shifts = rng.uniform(-kernel._MAX_SHIFT, kernel._MAX_SHIFT, 2000) * rng.choice([1, 1e-3], 2000)
    for angle, shift in zip(angles, shifts, strict=True):
        sine, cosine = kernel._rotated(np.sin(angle), np.cos(angle), shift)
        assert sine == pytest.approx(np.sin(angle + shift), abs=4e-16)
        assert cosine == pytest.approx(np.cos(angle + shift), abs=4e-16)


def test_one_compiled_specialization_serves_every_option() -> None:
    weights = _weights(0.3, 2, seed=12)
    for world, model, dmp, cost in itertools.product(
        (SIMULATOR, REALITY, _LAGGED_SIMULATOR), ("nonlinear", "linear"), DMP_FORMS, COST_FORMS
    ):
        rollout_cost(weights[0], world, seed=1, dmp=dmp, cost=cost, model=model)
        rollout(weights, world, seed=2, dmp=dmp, cost=cost, model=model)
    # One machine-code version (one compilation, one cache entry) for all of them.
    assert len(kernel.simulate.signatures) == 1


def test_kernel_compiles_without_a_writable_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    # No locator can serve a plain source file: what numba sees when no directory is writable.
    monkeypatch.setattr(numba.core.config, "CACHE_LOCATOR_CLASSES", "ZipCacheLocator")

    def double(value: float) -> float:
        return 2.0 * value

    with pytest.warns(RuntimeWarning, match="NUMBA_CACHE_DIR"):
        compiled = kernel._cached_jit(double)
    assert compiled(1.5) == 3.0


# --- Input validation --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("weights", "message"),
    [
        (np.zeros(23), r"\(23,\)"),
        (np.zeros((2, 25)), r"\(2, 25\)"),
        (np.zeros((0, 24)), r"\(0, 24\)"),
        (np.zeros((2, 3, 24)), r"\(2, 3, 24\)"),
        (np.r_[np.zeros(23), np.nan], "nan"),
        (np.r_[np.zeros(23), np.inf], "inf"),
        ("weights", "numeric"),
    ],
)
def test_bad_weights_raise_value_error(weights: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        rollout_cost(weights)  # type: ignore[arg-type]


def test_bad_options_raise_value_error() -> None:
    with pytest.raises(ValueError, match="'fancy'"):
        rollout_cost(np.zeros(24), dmp="fancy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'l2'"):
        rollout_cost(np.zeros(24), cost="l2")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'exact'"):
        rollout_cost(np.zeros(24), model="exact")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="int"):
        rollout_cost(np.zeros(24), world=3)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("old_dmp", "dmp", "old_cost", "cost"),
    [("paper", "normalized", "reference", "euclidean"), ("reference", "published", "paper", "l1")],
)
def test_earlier_form_names_give_bit_identical_rollouts(
    old_dmp: str, dmp: str, old_cost: str, cost: str
) -> None:
    assert check_dmp_form(old_dmp) == dmp and check_dmp_form(dmp) == dmp
    assert check_cost_form(old_cost) == cost and check_cost_form(cost) == cost
    weights = _weights(0.15, 3, seed=8)
    old = rollout(weights, "reality", seed=5, dmp=old_dmp, cost=old_cost)  # type: ignore[arg-type]
    new = rollout(weights, "reality", seed=5, dmp=dmp, cost=cost)  # type: ignore[arg-type]
    for field in ("cost", "tip", "feedforward", "fallen"):
        np.testing.assert_array_equal(getattr(old, field), getattr(new, field), field)
    assert basis_matrix(old_dmp) is basis_matrix(dmp)  # type: ignore[arg-type]
    np.testing.assert_array_equal(
        tracking_cost(old.tip.transpose(1, 0, 2), old.reference, old_cost),  # type: ignore[arg-type]
        tracking_cost(new.tip.transpose(1, 0, 2), new.reference, cost),  # type: ignore[arg-type]
    )
    tip, point = new.tip[:, 100], new.reference[100]
    np.testing.assert_array_equal(
        step_cost(tip.copy(), point, old_cost),  # type: ignore[arg-type]
        step_cost(tip.copy(), point, cost),  # type: ignore[arg-type]
    )
    # The task stores (and describes itself with) the new name, and searches the same box.
    task = PendulumTask(seed=1, dmp=old_dmp)  # type: ignore[arg-type]
    assert task.dmp == dmp and task.describe()["dmp"] == dmp
    for old_bound, bound in zip(search_box(old_dmp), search_box(dmp), strict=True):  # type: ignore[arg-type]
        np.testing.assert_array_equal(old_bound, bound)
    theta = np.full(24, 0.05)
    assert task.real(theta) == PendulumTask(seed=1, dmp=dmp).real(theta)  # type: ignore[arg-type]


def test_unknown_form_names_list_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match=r"dmp must be one of \('normalized', 'published'\)"):
        check_dmp_form("exact")
    with pytest.raises(ValueError, match=r"cost must be one of \('l1', 'euclidean'\).*'paper'"):
        check_cost_form("l2")
    with pytest.raises(ValueError, match="'corrected'"):
        PendulumTask(dmp="corrected")  # type: ignore[arg-type]


def test_batch_returns_an_array_and_single_a_float() -> None:
    batch = rollout_cost(np.zeros((2, 24)))
    assert isinstance(batch, np.ndarray) and batch.shape == (2,)
    assert isinstance(rollout_cost(np.zeros(24)), float)
    result = rollout(np.zeros(24))
    assert result.tip.shape == result.base.shape == result.angles.shape == (1, 2000, 2)
    assert result.time.shape == (2000,) and result.reference.shape == (2000, 2)
