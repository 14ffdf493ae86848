"""TuRBO-1: trust-region bookkeeping (BoTorch tutorial rules) driven by crafted values."""

from __future__ import annotations

import numpy as np
import pytest

from simtune.optimizers import TuRBO, make_optimizer

BOUNDS = ([0.0, 0.0], [2.0, 2.0])


def make(**overrides) -> TuRBO:
    settings = {"bounds": BOUNDS, "lengthscale": [0.3, 0.3], "n_candidates": 64, "seed": 0}
    return TuRBO(np.array([1.0, 1.0]), **{**settings, **overrides})


def tell(optimizer: TuRBO, value: float) -> np.ndarray:
    query = optimizer.ask()
    lower, upper = optimizer.trust_region() if optimizer.model.n else BOUNDS
    assert np.all((query.theta >= lower) & (query.theta <= upper))
    optimizer.tell(query, value)
    return query.theta


def test_defaults_follow_the_tutorial() -> None:
    optimizer = TuRBO(np.zeros(12), bounds=(np.zeros(12), np.ones(12)), lengthscale=0.5)
    assert optimizer.failure_tolerance == 12  # ⌈max(4/q, d/q)⌉ with q = 1
    assert optimizer.success_tolerance == 10
    assert optimizer.n_candidates == 2400  # min(5000, max(2000, 200·d))
    assert optimizer.state.length == 0.8
    assert optimizer.length_min == 0.5**7 and optimizer.length_max == 1.6


def test_trust_region_shrinks_after_failures_and_expands_after_successes() -> None:
    optimizer = make(success_tolerance=3)
    assert optimizer.failure_tolerance == 4
    tell(optimizer, 1.0)  # x0
    for _ in range(3):
        tell(optimizer, 0.0)
    assert optimizer.state.length == 0.8 and optimizer.state.failure_counter == 3
    tell(optimizer, 0.5)
    assert optimizer.state.length == 0.4 and optimizer.state.failure_counter == 0
    # Equal lengthscales: the TR is the box c ± L/2 times the bounds' width 2, around the best.
    centre = optimizer.model.train_X[int(optimizer.model.train_Y.argmax())].numpy()
    lower, upper = optimizer.trust_region()
    np.testing.assert_allclose(lower, np.maximum(centre - 0.4, 0.0))
    np.testing.assert_allclose(upper, np.minimum(centre + 0.4, 2.0))
    # An improvement smaller than 1e-3·|y*| is a failure.
    tell(optimizer, 1.0005)
    assert optimizer.state.success_counter == 0 and optimizer.state.failure_counter == 1
    for value in (2.0, 3.0):
        tell(optimizer, value)
    assert optimizer.state.length == 0.4 and optimizer.state.success_counter == 2
    tell(optimizer, 4.0)
    assert optimizer.state.length == 0.8 and optimizer.state.success_counter == 0
    for value in (5.0, 6.0, 7.0, 8.0, 9.0, 10.0):
        tell(optimizer, value)
    assert optimizer.state.length == 1.6  # capped at L_max


def test_restart_below_the_minimum_length_keeps_the_best_point() -> None:
    optimizer = make(failure_tolerance=1, length_min=0.2, n_init=2)
    x0 = tell(optimizer, 5.0)
    tell(optimizer, 1.0)  # first design point after x0
    history = []
    for _ in range(3):
        tell(optimizer, 0.0)
        history.append((optimizer.state.length, optimizer.state.restarts))
    # 0.8 → 0.4 → 0.2 → 0.1 < L_min: restart with L_init.
    assert history == [(0.4, 0), (0.2, 0), (0.8, 1)]
    assert optimizer.model.n == 0  # the new run forgets the data
    first = optimizer.ask()
    assert first.role == "initial"
    optimizer.tell(first, 0.0)
    second = optimizer.ask()
    assert second.role == "initial"
    np.testing.assert_array_equal(optimizer.theta, x0)


@pytest.mark.parametrize(
    ("acquisition", "sampler"), [("ts", "pathwise"), ("ts", "exact"), ("ei", "pathwise")]
)
def test_improves_a_smooth_function(acquisition: str, sampler: str) -> None:
    optimizer = make(acquisition=acquisition, sampler=sampler, raw_samples=16, num_restarts=2)
    f = lambda x: float(np.exp(-np.sum((x - [1.3, 0.8]) ** 2) / 0.3))  # noqa: E731
    for _ in range(12):
        query = optimizer.ask()
        optimizer.tell(query, f(query.theta))
    best = max(value for _, value in optimizer.history)
    assert f(optimizer.theta) == best
    assert best > f(np.array([1.0, 1.0])) + 0.1


def test_map_hyperparameters_are_refit() -> None:
    optimizer = make(hyperparameters="map")
    f = lambda x: float(np.sin(3 * x[0]) * np.cos(2 * x[1]))  # noqa: E731
    for _ in range(6):
        query = optimizer.ask()
        optimizer.tell(query, f(query.theta))
    assert not np.allclose(optimizer.kernel.lengthscale.numpy(), [0.3, 0.3])


def test_a_point_run_outside_the_bounds_keeps_the_trust_region_inside() -> None:
    optimizer = make()
    optimizer.tell(optimizer.ask(), 1.0, theta=[2.5, -0.5])  # the robot ran something else
    query = optimizer.ask()
    assert np.all((query.theta >= 0.0) & (query.theta <= 2.0))
    np.testing.assert_array_equal(optimizer.theta, [2.5, -0.5])  # the best *observed* point


def test_pathwise_and_exact_thompson_picks_follow_the_same_distribution() -> None:
    # Oracle: the exact joint sample. The argmax over the same candidates must have (nearly) the
    # same distribution under both samplers; the pathwise prior has 2048 Fourier features.
    f = lambda x: float(np.sin(2 * x[0]) + 0.5 * np.cos(3 * x[1]))  # noqa: E731
    optimizer = make(n_candidates=40)
    for _ in range(5):
        query = optimizer.ask()
        optimizer.tell(query, f(query.theta))
    lower, upper = optimizer.trust_region()
    counts = {}
    for sampler in ("pathwise", "exact"):
        optimizer.sampler = sampler
        optimizer.rng = np.random.default_rng(123)  # the same candidate sets for both samplers
        counts[sampler] = [tuple(optimizer._thompson_point(lower, upper)) for _ in range(3000)]
    # Candidate sets repeat draw for draw (same rng stream), so compare the picked coordinates'
    # distribution through a coarse histogram of where the pick lies.
    edges = [np.quantile([p[k] for p in counts["exact"]], [0.25, 0.5, 0.75]) for k in (0, 1)]

    def histogram(picks):
        cells = np.array([[np.searchsorted(edges[k], p[k]) for k in (0, 1)] for p in picks])
        return np.bincount(cells[:, 0] * 4 + cells[:, 1], minlength=16) / len(picks)

    distance = 0.5 * np.abs(histogram(counts["pathwise"]) - histogram(counts["exact"])).sum()
    assert distance < 0.08, distance


def test_the_pathwise_sample_is_the_default_and_unknown_samplers_are_refused() -> None:
    assert make().sampler == "pathwise" and make().config()["sampler"] == "pathwise"
    assert make(sampler="exact").config()["sampler"] == "exact"
    with pytest.raises(ValueError, match="sampler must be one of"):
        make(sampler="joint")


def _posterior_mean_argmax_brute_force(x: np.ndarray, y: np.ndarray, optimizer: TuRBO) -> int:
    # The GP posterior mean at the data, m + K (K + σ²I)⁻¹ (y − m), by a dense solve.
    lengthscale = optimizer.kernel.lengthscale.numpy()
    diff = (x[:, None, :] - x[None, :, :]) / lengthscale
    gram = optimizer.kernel.outputscale * np.exp(-0.5 * (diff**2).sum(-1))
    mean = optimizer.prior_mean
    posterior = mean + gram @ np.linalg.solve(gram + optimizer.noise * np.eye(len(y)), y - mean)
    return int(np.argmax(posterior))


def _design(**overrides) -> np.ndarray:
    """The initial design of `make(**overrides)` (it does not depend on the values told)."""
    optimizer = make(**overrides)
    points = []
    for _ in range(optimizer.n_init):
        query = optimizer.ask()
        points.append(query.theta)
        optimizer.tell(query, 0.0)
    return np.array(points)


def test_the_centre_and_the_recommendation_are_the_best_posterior_mean_point() -> None:
    # Noise 0.5: a lone high value amid low ones (an outlier) has a lower posterior mean than a
    # slightly lower value whose neighbours are good too.
    settings = {"noise": 0.5, "n_init": 8, "lengthscale": [0.6, 0.6]}
    x = _design(**settings)
    hub = x[1]
    values = 0.8 * np.exp(-np.sum((x - hub) ** 2, axis=1) / 2.0)
    lone = int(np.argmax(np.sum((x - hub) ** 2, axis=1)))
    values[lone] = 0.9
    for centre in ("posterior-mean", "best-observed"):
        optimizer = make(**settings, centre=centre)
        for value in values:
            query = optimizer.ask()
            optimizer.tell(query, float(value))
        assert optimizer.model.n == 8
        np.testing.assert_array_equal(np.array([q.theta for q, _ in optimizer.history]), x)
        best = (
            _posterior_mean_argmax_brute_force(x, values, optimizer)
            if centre == "posterior-mean"
            else lone
        )
        np.testing.assert_array_equal(optimizer._centre(), x[best])
        np.testing.assert_array_equal(optimizer.theta, x[best])
    assert _posterior_mean_argmax_brute_force(x, values, optimizer) != lone  # the rules differ


def test_the_recommendation_spans_every_run_and_minimize_flips_the_values() -> None:
    optimizer = make(failure_tolerance=1, length_min=0.3, n_init=2, direction="minimize")
    while optimizer.state.restarts == 0:
        query = optimizer.ask()
        optimizer.tell(query, float(np.sum((query.theta - 0.3) ** 2)))
    first_run = len(optimizer.history)
    for _ in range(3):  # the second run's points, all worse (larger) than the first run's
        optimizer.tell(optimizer.ask(), 10.0)
    x = np.array([q.theta for q, _ in optimizer.history])
    y = -np.array([v for _, v in optimizer.history])  # the model maximizes −f
    assert optimizer.model.n == 3  # the current run sees only its own points
    best = _posterior_mean_argmax_brute_force(x, y, optimizer)
    assert best < first_run
    np.testing.assert_array_equal(optimizer.theta, x[best])


def test_n_init_2d_gives_2d_initial_points_per_run() -> None:
    optimizer = TuRBO(
        np.full(3, 0.5),
        bounds=(np.zeros(3), np.ones(3)),
        lengthscale=0.4,
        n_init="2d",
        n_candidates=32,
    )
    assert optimizer.n_init == 6 and optimizer.config()["n_init"] == "2d"
    roles = []
    for _ in range(8):
        query = optimizer.ask()
        roles.append(query.role)
        optimizer.tell(query, float(-np.sum(query.theta**2)))
    assert roles == ["initial"] * 6 + ["query"] * 2


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"centre": "best"}, "centre must be one of"),
        ({"n_init": "3d"}, 'n_init must be a positive integer or "2d"'),
        ({"n_init": 0}, 'n_init must be a positive integer or "2d"'),
        ({"n_init": 2.5}, 'n_init must be a positive integer or "2d"'),
        ({"n_init": True}, 'n_init must be a positive integer or "2d"'),
    ],
)
def test_bad_centre_and_n_init_are_refused(overrides, message) -> None:
    with pytest.raises(ValueError, match=message):
        make(**overrides)
    with pytest.raises(ValueError, match=message):
        TuRBO.Config(bounds=BOUNDS, lengthscale=0.3, **overrides)


def test_the_centre_and_sampler_are_rebuilt_from_the_config() -> None:
    config = make().config()
    assert (config["centre"], config["sampler"]) == ("posterior-mean", "pathwise")
    rebuilt = make_optimizer("turbo", **{**config, "centre": "best-observed", "sampler": "exact"})
    assert (rebuilt.centre, rebuilt.sampler) == ("best-observed", "exact")
