"""hyperparameters="simulator" on GIBO, HCI-GIBO and S-HCI-GIBO: the prior design is asked as
simulator queries through ask/tell before the first real query, then real − sim pairs refine the
robot noise. Real optimizer runs on tiny budgets."""

from __future__ import annotations

import warnings
from collections import Counter

import numpy as np
import pytest

import simtune
from simtune.models.prior import PriorWarning, fit_prior, space_filling_design
from simtune.optimizers import GIBO, HCIGIBO, SHCIGIBO, make_optimizer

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
    # The model maximizes: its mean is estimated under N(−prior mean, σ_f²) (mean_sd = 1).
    expected = optimizer.model.gls_mean([], 1.0, -optimizer.prior.mean)[0]
    assert float(optimizer.model.mean) == pytest.approx(expected, rel=1e-12)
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
    # within a factor 4 of the variance of the noise actually drawn (0.05² in expectation). This
    # robot also differs by a small gap (0.05·θ_0), which the model may take for noise or for
    # gap: S-HCI-GIBO, whose gap variance stays at its prior unless the pairs reject it, ends at
    # 1/3.1 of the drawn variance here (the cases of a pure offset or pure noise, which the
    # issue's factor-3 target is about, are test_an_offset_or_white_noise_...).
    realized = float(np.mean(np.square(drawn)))
    assert 1 / 4 < first.noise / realized < 4, (first.pair_estimate.summary(), realized)
    assert float(first.model.noise[0]) == pytest.approx(first.noise)


@pytest.mark.parametrize("cls", [HCIGIBO, SHCIGIBO])
def test_a_few_pairs_cannot_collapse_the_robot_noise(cls) -> None:
    """Issue 27: the noise estimated from 3 pairs of a robot with noise sd 0.1 stays within a
    factor 10 of the truth (the earlier MAP fit fell to 1e-8 of it), and a noiseless robot's
    estimate stops at the floor 1e-6 σ_f², not at 1e-10."""
    optimizer = cls(X0, bounds=BOUNDS, hyperparameters="simulator", seed=0)
    real = make_real(0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PriorWarning)
        while len(optimizer._pairs) < 3:
            query = optimizer.ask()
            value = real(query.theta) if query.source == "real" else sim(query.theta)
            optimizer.tell(query, value)
        optimizer.ask()  # the next update refines from the 3 pairs
    assert optimizer.pair_estimate is not None
    assert 0.1 * 0.01 < optimizer.noise < 10 * 0.01, optimizer.pair_estimate.summary()
    noiseless = cls(X0, bounds=BOUNDS, hyperparameters="simulator", seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PriorWarning)
        simtune.optimize(noiseless, make_real(0.0), sim=sim, budget=12)
    assert noiseless.noise >= 1e-6 * noiseless.kernel.outputscale * (1 - 1e-12)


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


def test_the_simulator_noise_floor_is_a_setting() -> None:
    def fitted(**keywords):
        optimizer = SHCIGIBO(
            X0, bounds=BOUNDS, hyperparameters="simulator", prior_design=15, **keywords
        )
        simtune.optimize(optimizer, make_real(0.0), sim=sim, budget=1)
        return optimizer

    earlier = fitted(sim_noise_floor=1e-6)
    prior = earlier.prior
    # The earlier rule: the fitted simulator noise, floored at 1e-6 · σ_f² only.
    assert earlier.simulators["sim"].noise == pytest.approx(prior.sim_noise)
    assert prior.sim_model_noise(0.0) == prior.sim_noise
    assert prior.sim_model_noise(0.5) == pytest.approx(0.5 * prior.outputscale)
    # A stated simulator noise wins over the floor.
    assert fitted(sim_noise=0.3).simulators["sim"].noise == pytest.approx(0.3)
    # The default floor is the robot's, and the floor is part of the stored configuration.
    config = fitted().config()
    assert config["sim_noise_floor"] == pytest.approx(1e-3)
    rebuilt = make_optimizer("s-hci-gibo", **earlier.config())
    simtune.optimize(rebuilt, make_real(0.0), sim=sim, budget=1)
    assert float(rebuilt.model.noise[1]) == pytest.approx(prior.sim_noise)
    assert [q.theta.tolist() for q, _ in rebuilt.history] == [
        q.theta.tolist() for q, _ in earlier.history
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
    with pytest.raises(ValueError, match="unknown hyperprior settings"):
        HCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", hyperprior={"lengthscales": 1})
    with pytest.raises(ValueError, match="mean_sd must be a finite width"):
        HCIGIBO(X0, lengthscale=0.2, mean_sd=-1.0)
    with pytest.raises(ValueError, match="at least 2"):
        HCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", prior_design=1)
    with pytest.raises(ValueError, match="hyperpriors apply"):
        GIBO(X0, bounds=BOUNDS, hyperparameters="simulator", hyperpriors={})
    radius = HCIGIBO(X0, hyperparameters="simulator", prior_radius=0.1, prior_design=4)
    assert np.all(radius.ask().theta == X0)


def _offset_or_noise(shift: float, noise_std: float, seed: int = 1):
    rng = np.random.default_rng(seed)
    drawn: list[float] = []

    def real(theta: np.ndarray) -> float:
        drawn.append(noise_std * float(rng.standard_normal()))
        return sim(theta) + shift + drawn[-1]

    return real, drawn


@pytest.mark.parametrize("cls", [HCIGIBO, SHCIGIBO])
@pytest.mark.parametrize(("shift", "noise_std"), [(2.0, 0.05), (-1.5, 0.05), (0.0, 1.2)])
def test_an_offset_or_white_noise_leaves_the_lengthscales_and_delta_alone(
    cls, shift: float, noise_std: float
) -> None:
    """Issue 27: a robot that differs from the simulator by a constant or by noise has the
    simulator's gradient, so the search keeps the fitted lengthscales and δ (the earlier
    `narrow_on_gap` shrank them in every such run); the noise estimate is within a factor 3
    of the noise actually drawn, and the constant goes to the pairs' offset."""
    real, drawn = _offset_or_noise(shift, noise_std)
    optimizer = cls(X0, bounds=BOUNDS, hyperparameters="simulator", seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PriorWarning)
        simtune.optimize(optimizer, real, sim=sim, budget=25)
    prior = optimizer.prior
    assert np.array_equal(optimizer.lengthscale, prior.search_lengthscale)
    assert optimizer.delta == prior.delta
    realized = float(np.mean(np.square(drawn)))
    assert 1 / 3 < optimizer.noise / realized < 3, (optimizer.noise, realized)
    offset = optimizer.pair_estimate.mode_model.mean
    assert abs(offset - shift) < 0.5 + 2 * noise_std, offset


def test_the_removed_switches_are_refused_by_name() -> None:
    for name in ("narrow_on_gap", "robot_noise_floor"):
        with pytest.raises(TypeError, match=name):
            HCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", **{name: True})


def test_the_fitted_lengthscales_spread_by_the_fisher_interval_and_the_floor() -> None:
    """Each fitted lengthscale's own width is the simulator fit's Fisher interval and the
    hyperprior's `fitted_ard` floor added in quadrature (told lengthscales: no spread)."""
    from simtune.models.hyperposterior import ard_uncertainty

    widths = {}
    for floor in (0.0, 0.15):
        optimizer = HCIGIBO(
            X0,
            bounds=BOUNDS,
            hyperparameters="simulator",
            prior_design=12,
            seed=2,
            hyperprior={"fitted_ard": floor},
        )
        simtune.optimize(optimizer, make_real(0.0), sim=sim, budget=1)
        widths[floor] = optimizer._ard_sd
        lower, upper = optimizer._prior_region
        design = space_filling_design(X0, lower, upper, 12, 2)
        fisher = ard_uncertainty(
            design,
            optimizer.prior.search_lengthscale,
            optimizer.prior.outputscale,
            optimizer.prior.sim_noise,
        )
        assert np.allclose(optimizer._ard_sd, np.sqrt(fisher**2 + floor**2))
    assert np.all(widths[0.15] > widths[0.0])
    told = HCIGIBO(
        X0, bounds=BOUNDS, hyperparameters="simulator", prior_design=12, seed=2, lengthscale=0.3
    )
    simtune.optimize(told, make_real(0.0), sim=sim, budget=1)
    assert np.all(told._ard_sd == 0.0)


def test_s_hci_gibo_narrows_on_a_robot_rougher_than_its_simulator() -> None:
    """The point model's lengthscale factor comes from the robot's own rows (their marginal
    likelihood: f plus noise, whatever the simulator says). Oracle: that posterior equals the
    one of a robot-only model of the same rows. Behaviour: a robot that is the simulator
    squeezed around x0 narrows S-HCI-GIBO's lengthscales and δ at some updates (whether it does
    in a given run depends on where the run goes, so two squeezes are tried; with the
    posterior of all rows, which the simulator's smooth rows dominate, neither narrowed:
    issue 27, where on the pendulum S-HCI-GIBO fell where HCI-GIBO narrowed)."""
    from simtune.models.gp import MultiSourceDerivativeGP
    from simtune.models.hyperposterior import fit_hyperposterior

    narrowed = []
    for squeeze in (2.0, 6.0):

        def rough(theta: np.ndarray, squeeze: float = squeeze) -> float:
            return sim(squeeze * (theta - 0.5) + 0.5)

        optimizer = SHCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", seed=0)
        n_real = 0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PriorWarning)
            while n_real < 25:
                query = optimizer.ask()
                value = rough(query.theta) if query.source == "real" else sim(query.theta)
                optimizer.tell(query, value)
                n_real += query.source == "real"
                if optimizer.prior is not None:
                    ratio = optimizer.lengthscale / optimizer.prior.search_lengthscale
                    assert np.allclose(ratio, ratio[0])  # one common factor
                    if ratio[0] < 0.9:
                        narrowed.append(squeeze)
                        assert optimizer.delta / optimizer.prior.delta == pytest.approx(ratio[0])
    assert narrowed

    model = optimizer.model
    rows = (model.train_source == 0).nonzero().reshape(-1)
    robot = MultiSourceDerivativeGP(
        model.train_X[rows],
        model.train_Y[rows],
        kernel=optimizer._centre["kernel"],
        noise=float(optimizer._centre["noise"][0]),
        mean=model.mean,
    )
    oracle = fit_hyperposterior(
        robot,
        optimizer._hyperprior,
        optimizer._normals,
        sources=(),
        level_sd=1.0,
        centre=optimizer.prior_mean,
    )
    ours = optimizer._robot_evidence()
    assert ours.names == oracle.names
    assert np.allclose(ours.mode, oracle.mode, atol=1e-8)
    assert np.allclose(ours.covariance, oracle.covariance, atol=1e-8)


def test_the_gap_variance_moves_only_as_far_as_the_data_reject_the_prior() -> None:
    """One rule for the robot model's factors: S-HCI-GIBO's gap variance is the fitted prior's
    times the factor nearest 1 that the pairs' posterior admits, and that the posterior of all
    rows then admits (the rule of the lengthscales); the robot noise is what the mode of the
    pairs' total noise leaves after the simulator's, at least half of that total (the split
    the pairs cannot identify), times the mode factor of the posterior of all rows."""
    optimizer = SHCIGIBO(X0, bounds=BOUNDS, hyperparameters="simulator", seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PriorWarning)
        simtune.optimize(optimizer, make_real(0.05), sim=sim, budget=8)
        optimizer._refined_pairs = -1  # refine again from the pairs the run ended with
        optimizer._refine()
    pairs = optimizer.pair_estimate
    hyper = optimizer._hyperposterior()
    expected = (
        optimizer._initial_gap
        * pairs.supported_factor("outputscale")
        * hyper.supported_factor("gap")
    )
    gap = optimizer.model.gaps[optimizer._gap_index()]
    assert gap.outputscale == pytest.approx(expected, rel=1e-12)
    sim_noise = optimizer.prior.sim_noise
    total = (optimizer._fitted_noise + sim_noise) * pairs.factor("noise")
    noise = max(total - sim_noise, 0.5 * total) * hyper.factor("noise")
    assert optimizer.noise == pytest.approx(noise, rel=1e-12)
