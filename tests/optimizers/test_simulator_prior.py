"""hyperparameters="simulator" on GIBO, HCI-GIBO and S-HCI-GIBO: the prior design is asked as
simulator queries through ask/tell before the first real query, then real − sim pairs refine the
robot noise. Real optimizer runs on tiny budgets."""

from __future__ import annotations

import warnings
from collections import Counter

import numpy as np
import pytest

import simtune
from simtune.models.prior import PriorWarning, fit_gap, fit_prior, space_filling_design
from simtune.optimizers import GIBO, HCIGIBO, SHCIGIBO

D = 3
BOUNDS = (np.zeros(D), np.ones(D))
X0 = np.full(D, 0.5)


def sim(theta: np.ndarray) -> float:
    return float(np.sin(4 * theta[0]) + np.cos(3 * theta[1]) + 0.5 * theta[2] ** 2)


def make_real(noise_std: float, seed: int = 1, drawn: list | None = None):
    rng = np.random.default_rng(seed)

    def real(theta: np.ndarray) -> float:
        noise = noise_std * float(rng.standard_normal())
        if drawn is not None:
            drawn.append(noise)
        return sim(theta) + 0.05 * theta[0] + noise

    return real


@pytest.mark.parametrize("cls", [GIBO, HCIGIBO, SHCIGIBO])
def test_the_design_is_asked_from_the_simulator_before_any_real_query(cls) -> None:
    optimizer = cls(X0, bounds=BOUNDS, hyperparameters="simulator", prior_design=12, seed=2)
    assert "sim" in optimizer.sources
    design = space_filling_design(X0, *BOUNDS, 12, seed=2)
    for point in design:
        query = optimizer.ask()
        assert (query.source, query.role) == ("sim", "prior")
        assert np.array_equal(query.theta, point)
        optimizer.tell(query, sim(query.theta))
    # The fitted prior is the library function's on the same simulator and seed.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PriorWarning)
        expected = fit_prior(sim, X0, BOUNDS, n=12, seed=2)
    assert np.allclose(optimizer.prior.lengthscale, expected.lengthscale)
    assert np.allclose(optimizer.lengthscale, expected.search_lengthscale)
    assert np.allclose(expected.search_lengthscale, np.minimum(expected.lengthscale, 1.0))
    assert optimizer.delta == pytest.approx(expected.delta)
    assert optimizer.noise == pytest.approx(expected.robot_noise)
    # After the first real evaluation, the same θ is asked from the simulator (a pair).
    query = optimizer.ask()
    while query.source != "real":
        optimizer.tell(query, sim(query.theta))
        query = optimizer.ask()
    optimizer.tell(query, sim(query.theta) + 0.01)
    pair = optimizer.ask()
    assert (pair.source, pair.role) == ("sim", "pair")
    assert np.array_equal(pair.theta, query.theta)


def test_given_values_override_the_fitted_ones_and_minimize_keeps_the_sign() -> None:
    optimizer = HCIGIBO(
        X0,
        bounds=BOUNDS,
        hyperparameters="simulator",
        prior_design=20,
        noise=0.02,
        delta=0.1,
        direction="minimize",
    )
    result = simtune.optimize(optimizer, make_real(0.0), sim=sim, budget=2)
    assert optimizer.noise == pytest.approx(0.02) and optimizer.delta == 0.1
    # The prior mean is in the user's direction (sim > 0 on average), as fit_prior returns it.
    assert optimizer.prior.mean > 0 and optimizer.prior_mean == optimizer.prior.mean
    assert float(optimizer.model.mean) == pytest.approx(-optimizer.prior.mean)  # maximized
    assert result.counts["sim"] >= 20


@pytest.mark.parametrize("cls", [HCIGIBO, SHCIGIBO])
def test_a_run_repeats_exactly_and_estimates_the_robot_noise_from_pairs(cls) -> None:
    drawn: list[float] = []

    def run(record=None):
        optimizer = cls(X0, bounds=BOUNDS, hyperparameters="simulator", seed=0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PriorWarning)
            real = make_real(0.05, drawn=record)
            result = simtune.optimize(optimizer, real, sim=sim, budget=25)
        return optimizer, result

    first, result = run(drawn)
    second, _ = run()
    assert [q.theta.tolist() for q, _ in first.history] == [
        q.theta.tolist() for q, _ in second.history
    ]
    roles = Counter((e.source, e.role) for e in result.history)
    assert roles[("sim", "prior")] == first.prior.n == 10 * D
    assert roles[("sim", "pair")] >= 24
    assert result.n_real == 25
    # The simulator is deterministic, so the noise of real − sim is the robot's: the estimate is
    # within a factor 3 of the variance of the noise actually drawn (0.05² in expectation).
    realized = float(np.mean(np.square(drawn)))
    assert 1 / 3 < first.noise / realized < 3, (first.gap_estimate, realized)
    assert float(first.model.noise[0]) == pytest.approx(first.noise)


@pytest.mark.parametrize("cls", [HCIGIBO, SHCIGIBO])
def test_the_robot_noise_floor_keeps_the_refined_noise_at_its_initial_value(cls) -> None:
    def run(noise_std: float, floor: bool):
        optimizer = cls(
            X0, bounds=BOUNDS, hyperparameters="simulator", seed=0, robot_noise_floor=floor
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PriorWarning)
            simtune.optimize(optimizer, make_real(noise_std), sim=sim, budget=12)
        return optimizer

    # A noiseless robot: the pairs' estimate falls far below the initial noise; the floor
    # keeps the model's robot noise at the initial value, the estimate itself is unchanged.
    free, floored = run(0.0, False), run(0.0, True)
    initial = floored.prior.robot_noise
    assert free.gap_estimate.robot_noise < 0.1 * initial and free.noise < 0.1 * initial
    assert floored.gap_estimate.robot_noise < 0.1 * initial
    assert floored.noise == initial and float(floored.model.noise[0]) == initial
    # A robot much noisier than the floor: once the pairs show it, the estimate is used as is.
    noisy = run(1.0, True)
    assert noisy.noise == noisy.gap_estimate.robot_noise > 10 * initial


def test_s_hci_gibo_defaults_the_gap_and_beta_from_the_fitted_prior() -> None:
    optimizer = SHCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", prior_design=15)
    simtune.optimize(optimizer, make_real(0.0), sim=sim, budget=1)
    prior = optimizer.prior
    gap = optimizer.simulators["sim"]
    assert np.allclose(gap.lengthscale, prior.search_lengthscale)
    assert gap.outputscale == pytest.approx(prior.gap_outputscale)
    # The simulator is deterministic: its fitted noise is far below the floor 1e-3 · σ_f², so
    # its observations in the model get the floor (and the model holds that noise).
    assert prior.sim_noise < 1e-4 * prior.outputscale
    assert gap.noise == pytest.approx(1e-3 * prior.outputscale)
    assert float(optimizer.model.noise[1]) == pytest.approx(gap.noise)
    assert prior.optimizer_kwargs("s-hci-gibo")["sim_noise"] == pytest.approx(gap.noise)
    trace = prior.outputscale * np.sum(prior.search_lengthscale**-2.0)
    assert optimizer.beta == pytest.approx(1e-3 * trace)


def test_the_simulator_noise_floor_is_a_setting_and_old_studies_keep_theirs() -> None:
    def fitted(**keywords):
        optimizer = SHCIGIBO(
            X0, bounds=BOUNDS, hyperparameters="simulator", prior_design=15, **keywords
        )
        simtune.optimize(optimizer, make_real(0.0), sim=sim, budget=1)
        return optimizer

    legacy = fitted(sim_noise_floor=1e-6)
    prior = legacy.prior
    # The earlier rule: the fitted simulator noise, floored at 1e-6 · σ_f² only.
    assert legacy.simulators["sim"].noise == pytest.approx(prior.sim_noise)
    assert prior.sim_model_noise(0.0) == prior.sim_noise
    assert prior.sim_model_noise(0.5) == pytest.approx(0.5 * prior.outputscale)
    # A stated simulator noise wins over the floor.
    assert fitted(sim_noise=0.3).simulators["sim"].noise == pytest.approx(0.3)
    # A configuration stored before the key existed is rebuilt with the earlier floor ...
    config = fitted().config()
    assert config["sim_noise_floor"] == pytest.approx(1e-3)
    del config["sim_noise_floor"]
    assert SHCIGIBO.from_config(config).settings.sim_noise_floor == pytest.approx(1e-6)
    # ... and then runs exactly as the legacy optimizer.
    rebuilt = SHCIGIBO.from_config(config)
    simtune.optimize(rebuilt, make_real(0.0), sim=sim, budget=1)
    assert float(rebuilt.model.noise[1]) == pytest.approx(prior.sim_noise)
    assert [q.theta.tolist() for q, _ in rebuilt.history] == [
        q.theta.tolist() for q, _ in legacy.history
    ]
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sim_noise_floor must be a finite fraction"):
            SHCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", sim_noise_floor=bad)


def test_bad_settings_are_rejected_with_clear_errors() -> None:
    with pytest.raises(TypeError, match="needs lengthscale"):
        HCIGIBO(X0, bounds=BOUNDS)
    with pytest.raises(ValueError, match=r"needs bounds or prior_radius|needs a design region"):
        HCIGIBO(X0, hyperparameters="simulator")
    with pytest.raises(ValueError, match="need hyperparameters='simulator'"):
        HCIGIBO(X0, lengthscale=0.2, prior_design=5)
    for name in ("narrow_on_gap", "robot_noise_floor"):
        with pytest.raises(ValueError, match="robot_noise_floor need hyperparameters='simulator'"):
            HCIGIBO(X0, lengthscale=0.2, **{name: True})
        with pytest.raises(TypeError, match=f"{name} must be True or False, got 'yes'"):
            HCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", **{name: "yes"})
    with pytest.raises(ValueError, match="at least 2"):
        HCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", prior_design=1)
    with pytest.raises(ValueError, match="hyperpriors apply"):
        GIBO(X0, bounds=BOUNDS, hyperparameters="simulator", hyperpriors={})
    radius = HCIGIBO(X0, hyperparameters="simulator", prior_radius=0.1, prior_design=4)
    assert np.all(radius.ask().theta == X0)


def make_rough_real(seed: int = 1):
    """A robot whose difference to the simulator varies far more than the simulator does."""
    rng = np.random.default_rng(seed)

    def real(theta: np.ndarray) -> float:
        return sim(theta) + 6.0 * np.sin(9 * theta[0] + 7 * theta[1]) + 0.01 * rng.standard_normal()

    return real


def _run_narrowing(cls, real, budget=20, **keywords):
    keywords = {"narrow_on_gap": True, **keywords}
    optimizer = cls(X0, bounds=BOUNDS, hyperparameters="simulator", seed=0, **keywords)
    estimates: list[float] = []
    fit = optimizer._fit_gap

    def recording(*args, **kwargs):  # the gap variance of every fit (early ones too)
        estimate = fit(*args, **kwargs)
        estimates.append(estimate.outputscale)
        return estimate

    optimizer._fit_gap = recording
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PriorWarning)
        simtune.optimize(optimizer, real, sim=sim, budget=budget)
    narrowed = [w for w in caught if "narrowed" in str(w.message)]
    return optimizer, estimates, narrowed


@pytest.mark.parametrize("cls", [HCIGIBO, SHCIGIBO])
def test_a_robot_that_varies_more_than_the_simulator_narrows_the_search(cls) -> None:
    optimizer, estimates, narrowed = _run_narrowing(cls, make_rough_real())
    prior = optimizer.prior
    signal = prior.outputscale
    # The scale is the smallest √(σ_f²/gap) over the refinements so far (it only shrinks).
    expected = min([1.0, *(np.sqrt(signal / g) for g in estimates if g > signal)])
    assert expected < 0.8, estimates  # the gap really was larger than σ_f²
    assert optimizer.trust_scale == pytest.approx(expected, rel=1e-12)
    assert np.allclose(optimizer.lengthscale, prior.search_lengthscale * expected, rtol=1e-12)
    assert optimizer.delta == pytest.approx(prior.delta * expected, rel=1e-12)
    assert len(narrowed) == 1 and "exceeds the simulator's signal variance" in str(
        narrowed[0].message
    )
    if cls is SHCIGIBO:
        gap = optimizer.model.gaps[optimizer._gap_index()]
        assert np.allclose(gap.lengthscale.numpy(), prior.search_lengthscale * expected)
        trace = prior.outputscale * np.sum((prior.search_lengthscale * expected) ** -2.0)
        assert optimizer.beta == pytest.approx(1e-3 * trace, rel=1e-10)


def test_the_narrowing_decides_from_the_first_pair_and_leaves_the_noise_for_three() -> None:
    optimizer = HCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", seed=0, narrow_on_gap=True)
    real = make_rough_real()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PriorWarning)
        while optimizer.trust_scale == 1.0 and len(optimizer._pairs) < 3:
            query = optimizer.ask()
            optimizer.tell(query, real(query.theta) if query.source == "real" else sim(query.theta))
    pairs = optimizer._pairs
    assert optimizer.trust_scale < 1.0 and 1 <= len(pairs) < 3, (optimizer.trust_scale, pairs)
    # The decision of the first pair(s) is √(σ_f²/gap) of the gap fitted on exactly them...
    prior = optimizer.prior
    gap = fit_gap(
        np.stack([p[0] for p in pairs]),
        np.array([p[1] - p[2] for p in pairs]),
        prior.search_lengthscale,
        outputscale=prior.gap_outputscale,
        noise=prior.robot_noise,
        sim_noise=prior.sim_noise,
    ).outputscale
    assert optimizer.trust_scale == pytest.approx(np.sqrt(optimizer.prior.outputscale / gap))
    # ... and the robot noise and the gap estimate still wait for three pairs.
    assert optimizer.gap_estimate is None and optimizer.noise == optimizer._initial_noise


def test_narrowing_is_off_by_default_and_leaves_given_values_alone() -> None:
    default = HCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", seed=0)
    assert default.settings.narrow_on_gap is False
    off, _, narrowed = _run_narrowing(HCIGIBO, make_rough_real(), narrow_on_gap=False)
    assert off.trust_scale == 1.0 and not narrowed
    assert np.allclose(off.lengthscale, off.prior.search_lengthscale)
    given, _, _ = _run_narrowing(HCIGIBO, make_rough_real(), lengthscale=0.3, delta=0.1)
    assert given.trust_scale < 1.0  # the robot's pairs did show the large gap
    assert np.allclose(given.lengthscale, 0.3) and given.delta == 0.1


def test_a_robot_close_to_the_simulator_runs_exactly_as_without_narrowing() -> None:
    runs = [
        _run_narrowing(SHCIGIBO, make_real(0.05), narrow_on_gap=switch)[0]
        for switch in (True, False)
    ]
    assert runs[0].trust_scale == 1.0
    assert [q.theta.tolist() for q, _ in runs[0].history] == [
        q.theta.tolist() for q, _ in runs[1].history
    ]
