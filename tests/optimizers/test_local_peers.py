"""MPD, MinUCB and LA-MinUCB: each decision against a dense grid in 1-D, the walk's stopping
rule, argument checks, and progress on a smooth 2-d function with a small budget."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from simtune import optimize
from simtune.acquisition.confidence import LookAheadBound, lower_bound
from simtune.acquisition.descent import ExpectedAscent, most_probable_ascent
from simtune.optimizers import MPD, LAMinUCB, MinUCB, make_optimizer

BOUNDS = ([0.0], [1.0])


def bumpy(theta: np.ndarray) -> float:
    x = float(np.asarray(theta)[0])
    return float(np.sin(6.0 * x) + 0.5 * x)


def advance(optimizer, until) -> None:
    """Tell noiseless values of `bumpy` until `until(optimizer)` holds (at most 200 tells)."""
    for _ in range(200):
        if until(optimizer):
            return
        query = optimizer.ask()
        optimizer.tell(query, bumpy(query.theta))
    raise AssertionError("condition never reached")


def grid(lower: float, upper: float, count: int = 4001) -> torch.Tensor:
    return torch.linspace(lower, upper, count, dtype=torch.float64).reshape(-1, 1)


def box(theta: np.ndarray, delta: float) -> tuple[float, float]:
    return max(0.0, float(theta[0]) - delta), min(1.0, float(theta[0]) + delta)


def test_minucb_step_is_the_best_lower_bound_of_the_local_region() -> None:
    optimizer = MinUCB([0.3], lengthscale=0.15, bounds=BOUNDS, delta=0.2, beta=1.0, seed=1)
    for update in range(3):
        advance(optimizer, lambda o, k=update: len(o.updates) > k and o.updates[k].step is not None)
        start = optimizer.updates[update].theta
        lower, upper = box(start, 0.2)
        points = grid(lower, upper)
        values = lower_bound(optimizer.model, points, optimizer.beta)
        chosen = optimizer.theta
        assert lower - 1e-12 <= chosen[0] <= upper + 1e-12
        value = float(lower_bound(optimizer.model, torch.as_tensor(chosen).reshape(1, 1), 1.0)[0])
        assert value >= float(values.max()) - 1e-6
        assert chosen[0] == pytest.approx(float(points[int(torch.argmax(values))][0]), abs=2e-3)


def test_la_minucb_query_maximizes_the_look_ahead_bound_over_a_grid_of_pairs() -> None:
    optimizer = LAMinUCB([0.6], lengthscale=0.15, bounds=BOUNDS, delta=0.2, beta=1.0, seed=2)
    checked = 0
    for _ in range(12):
        query = optimizer.ask()
        if query.role == "query":
            lower, upper = box(optimizer.theta, 0.2)
            points = grid(lower, upper, 401)
            z, x = torch.meshgrid(points[:, 0], points[:, 0], indexing="ij")
            look = LookAheadBound(optimizer.model, 1.0)
            best = float(look(torch.stack([z.reshape(-1), x.reshape(-1)], 1)).max())
            chosen = torch.cat([torch.tensor(query.theta.copy()).expand(401, 1), points], 1)
            assert float(look(chosen).max()) >= best - 1e-4
            checked += 1
        optimizer.tell(query, bumpy(query.theta))
    assert checked >= 6


def test_mpd_query_maximizes_its_acquisition_and_the_walk_stops_below_the_threshold() -> None:
    optimizer = MPD([0.2], lengthscale=0.15, bounds=BOUNDS, delta=0.2, seed=3)
    for _ in range(10):
        query = optimizer.ask()
        if query.role == "query":
            lower, upper = box(optimizer.theta, 0.2)
            acquisition = ExpectedAscent(optimizer.model, optimizer.theta)
            best = float(acquisition(grid(lower, upper)).max())
            value = float(acquisition(torch.tensor(query.theta.copy()).reshape(1, 1))[0])
            assert value >= best * (1 - 1e-6) - 1e-9
        optimizer.tell(query, bumpy(query.theta))
    finished = [u for u in optimizer.updates if u.step is not None]
    assert finished and len(optimizer.walk_lengths) == len(finished)
    for record, moves in zip(finished, optimizer.walk_lengths, strict=True):
        # Every move has length walk_step (clipping at the bounds can only shorten it).
        assert np.linalg.norm(record.step) <= moves * optimizer.walk_step + 1e-12
        assert record.probability is not None
    # The model has not changed since the last walk ended: p* there is below the threshold
    # unless the walk hit the bounds.
    end = optimizer.theta
    posterior = optimizer.model.gradient_posterior(end)
    probability = most_probable_ascent(posterior.mean, posterior.covariance).probability
    assert probability < optimizer.threshold or end[0] in (0.0, 1.0)


@pytest.mark.parametrize(
    ("cls", "kwargs"),
    [
        (MPD, {"threshold": 0.4}),
        (MPD, {"threshold": 1.0}),
        (MPD, {"walk_step": 0.0}),
        (MPD, {"max_walk_steps": -1}),
        (MinUCB, {"beta": 0.0}),
        (LAMinUCB, {"beta": float("nan")}),
        (LAMinUCB, {"gradient": "numeric"}),
    ],
)
def test_bad_arguments_are_rejected(cls, kwargs) -> None:
    with pytest.raises(ValueError):
        cls([0.5], lengthscale=0.2, **kwargs)


def quadratic(theta: np.ndarray) -> float:
    return float(-np.sum((np.asarray(theta) - [0.7, 0.3]) ** 2))


@pytest.mark.parametrize("cls", [MPD, MinUCB, LAMinUCB])
def test_each_method_improves_a_smooth_function(cls) -> None:
    optimizer = cls(
        [0.3, 0.7], lengthscale=[0.4, 0.4], bounds=([0, 0], [1, 1]), num_restarts=2, seed=0
    )
    result = optimize(optimizer, quadratic, budget=24)
    assert quadratic(result.theta) > quadratic(np.array([0.3, 0.7])) + 0.1


# ---------------------------------------------------------------------- mean="first"
def test_mean_first_asks_what_the_same_optimizer_given_that_mean_asks() -> None:
    """Oracle: an optimizer told the first robot value as its constant mean from the start.
    The first query (θ0) does not depend on the mean, so every later one must be identical."""
    x0 = np.array([0.3, 0.6])

    def cost(theta: np.ndarray) -> float:
        return 3.0 + float(np.sum((np.asarray(theta) - 0.7) ** 2))

    settings = dict(lengthscale=0.3, outputscale=1.0, noise=1e-4, direction="minimize", seed=3)
    first = LAMinUCB(x0, mean="first", **settings)
    fixed = LAMinUCB(x0, mean=cost(x0), **settings)
    for _ in range(8):
        a, b = first.ask(), fixed.ask()
        np.testing.assert_array_equal(a.theta, b.theta)
        first.tell(a, cost(a.theta))
        fixed.tell(b, cost(b.theta))
    assert first.prior_mean == pytest.approx(cost(x0))
    assert first.model.mean == fixed.model.mean == -cost(x0)  # maximize convention


def test_mean_first_moves_la_minucb_off_the_optimistic_corners() -> None:
    """With costs far above the prior mean 0 the look-ahead rule queries away from the data;
    with mean="first" the first query after θ0 stays closer to θ0 (the bound is no longer
    optimistic everywhere unexplored)."""
    x0 = np.full(4, 0.5)

    def cost(theta: np.ndarray) -> float:
        return 3.0 + float(np.sum((np.asarray(theta) - 0.6) ** 2))

    distances = {}
    for mean in (None, "first"):
        optimizer = LAMinUCB(
            x0,
            mean=mean,
            lengthscale=0.3,
            outputscale=1.0,
            noise=1e-4,
            delta=0.3,
            direction="minimize",
            bounds=([0.0] * 4, [1.0] * 4),
            seed=0,
        )
        query = optimizer.ask()
        optimizer.tell(query, cost(query.theta))
        distances[mean] = float(np.linalg.norm(optimizer.ask().theta - x0))
    assert distances["first"] < distances[None]


@pytest.mark.parametrize(
    ("mean", "extra", "message"),
    [
        ("last", {}, "a number, 'first' or 'gls'"),
        (float("nan"), {}, "finite"),
        ("first", {"hyperparameters": "simulator"}, "both set the prior mean"),
    ],
)
def test_mean_is_checked(mean, extra, message) -> None:
    kwargs = {"lengthscale": 0.3} if not extra else {}
    with pytest.raises(ValueError, match=message):
        MinUCB(np.zeros(2), mean=mean, **kwargs, **extra)


# ---------------------------------------------------------------------- gradient="autograd"
@pytest.mark.parametrize("cls", [MinUCB, LAMinUCB])
def test_closed_form_and_autograd_gradients_ask_nearly_the_same_points(cls) -> None:
    """The same bounds and gradients to rounding. Told the same points, the two ask the same
    to L-BFGS-B's stopping here (~1e-12); flatter bounds move it more (up to ~1e-3 in the
    pinned cases, which is why the recorded studies keep autograd)."""
    settings = dict(
        lengthscale=[0.3, 0.4], bounds=([0, 0], [1, 1]), num_restarts=2, raw_samples=16, seed=4
    )
    fast = cls([0.4, 0.6], **settings)
    slow = cls([0.4, 0.6], gradient="autograd", **settings)
    assert (fast.gradient, slow.gradient) == ("closed-form", "autograd")
    for _ in range(10):
        a, b = fast.ask(), slow.ask()
        assert (a.source, a.role, a.update) == (b.source, b.role, b.update)
        np.testing.assert_allclose(a.theta, b.theta, atol=1e-6, rtol=0)
        fast.tell(a, quadratic(a.theta))
        slow.tell(b, quadratic(a.theta), theta=a.theta)


@pytest.mark.parametrize("cls", [MinUCB, LAMinUCB])
def test_the_gradient_rule_is_rebuilt_from_the_config(cls) -> None:
    config = cls([0.5], lengthscale=0.2).config()
    assert config["gradient"] == "closed-form"
    assert make_optimizer(cls.method, **config).gradient == "closed-form"
    config["gradient"] = "autograd"
    assert make_optimizer(cls.method, **config).gradient == "autograd"
