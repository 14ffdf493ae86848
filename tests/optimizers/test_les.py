"""LES wrapper: improves a smooth 2-d function, keeps torch's global state, recommends x*."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from simtune.optimizers import LES, make_optimizer

BOUNDS = ([0.0, 0.0], [1.0, 1.0])
CHEAP = {"num_path_samples": 8, "num_descent_steps": 16, "raw_samples": 16, "num_restarts": 2}


def bump(theta: np.ndarray) -> float:
    return float(np.exp(-np.sum((np.asarray(theta) - [0.7, 0.35]) ** 2) / 0.08))


def test_improves_a_smooth_function_within_a_small_budget() -> None:
    optimizer = LES(
        np.full(2, 0.5), bounds=BOUNDS, lengthscale=0.2, learning_rate=0.05, seed=0, **CHEAP
    )
    for _ in range(10):
        query = optimizer.ask()
        optimizer.tell(query, bump(query.theta))
    # From f(x0) = 0.46; 10 uniform random points reach 0.9 with probability ≈ 0.24.
    assert bump(optimizer.theta) > 0.9


def test_incumbent_is_the_best_posterior_mean_point() -> None:
    optimizer = LES(np.full(2, 0.5), bounds=BOUNDS, lengthscale=0.2, seed=2, **CHEAP)
    rng = np.random.default_rng(0)
    for _ in range(4):
        query = optimizer.ask()
        optimizer.tell(query, bump(query.theta) + 0.2 * rng.standard_normal())
    points = np.array([q.theta for q, _ in optimizer.history])
    means = optimizer.model.posterior(points).mean.numpy()
    np.testing.assert_array_equal(optimizer.theta, points[np.argmax(means)])


def test_leaves_torch_global_rng_and_threads_alone() -> None:
    optimizer = LES(np.full(2, 0.5), bounds=BOUNDS, lengthscale=0.2, seed=1, **CHEAP)
    optimizer.tell(optimizer.ask(), 0.3)
    state = torch.get_rng_state()
    threads = torch.get_num_threads()
    optimizer.tell(optimizer.ask(), 0.5)  # builds and maximizes one LES acquisition
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.get_num_threads() == threads


def test_needs_bounds_and_positive_settings() -> None:
    with pytest.raises(ValueError, match="bounds"):
        LES(np.zeros(2), bounds=None, lengthscale=0.2)
    with pytest.raises(ValueError, match="num_path_samples"):
        LES(np.zeros(2), bounds=BOUNDS, lengthscale=0.2, num_path_samples=0)


def test_an_incumbent_run_outside_the_bounds_is_clipped() -> None:
    optimizer = LES(np.full(2, 0.5), bounds=BOUNDS, lengthscale=0.2, seed=3, **CHEAP)
    optimizer.tell(optimizer.ask(), 1.0, theta=[1.2, 0.5])
    query = optimizer.ask()
    assert np.all((query.theta >= 0.0) & (query.theta <= 1.0))


def test_the_query_is_the_support_point_with_the_largest_library_acquisition() -> None:
    """Brute force: rebuild BoTorch's full `LocalEntropySearch` with the decision's seed and
    model, evaluate it at its own support points, take the argmax (the query, to rounding)."""
    import copy

    from botorch.utils.sampling import manual_seed
    from botorch_community.acquisition import LocalEntropySearch

    optimizer = LES(np.full(2, 0.5), bounds=BOUNDS, lengthscale=0.2, seed=4, **CHEAP)
    rng = np.random.default_rng(1)
    for step in range(5):
        query = optimizer.ask()
        generator = copy.deepcopy(optimizer.rng)  # the decision draws its seed from here
        optimizer.tell(query, bump(query.theta) + 0.05 * rng.standard_normal())
        if step == 0:
            continue
        lower, upper = optimizer._box()
        incumbent = torch.as_tensor(optimizer.theta, dtype=torch.float64)
        with manual_seed(int(generator.integers(2**31 - 1))):
            library = LocalEntropySearch(
                optimizer.model.to_botorch(),
                **optimizer._library_arguments(incumbent, lower, upper),
            )
        support = torch.stack(library.sequence_X_per_path).reshape(-1, 2)
        with torch.no_grad():
            values = library(support.unsqueeze(-2))
        chosen = optimizer.ask().theta
        # To rounding, not bit for bit: simtune ascends the library's paths without autograd
        # (tests/optimizers/test_les_paths.py), so the support points differ by ~1e-14.
        np.testing.assert_allclose(
            chosen, support[int(torch.argmax(values))].numpy(), rtol=0, atol=1e-10
        )


def test_the_continuous_query_rule_is_rebuilt_from_its_config() -> None:
    continuous = LES(
        np.full(2, 0.5), bounds=BOUNDS, lengthscale=0.2, query="continuous", seed=6, **CHEAP
    )
    config = continuous.config()
    assert config["query"] == "continuous"
    rebuilt = make_optimizer("les", **config)
    assert rebuilt.query == "continuous"
    for _ in range(3):
        a, b = continuous.ask(), rebuilt.ask()
        np.testing.assert_array_equal(a.theta, b.theta)
        continuous.tell(a, bump(a.theta))
        rebuilt.tell(b, bump(b.theta))
    default = LES(np.full(2, 0.5), bounds=BOUNDS, lengthscale=0.2)
    assert default.query == "support"
    assert make_optimizer("les", **default.config()).query == "support"


def test_refuses_an_unknown_query_rule() -> None:
    with pytest.raises(ValueError, match="query must be one of"):
        LES(np.zeros(2), bounds=BOUNDS, lengthscale=0.2, query="grid")
