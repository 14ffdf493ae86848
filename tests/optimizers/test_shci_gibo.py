"""S-HCI-GIBO (Algorithm 2): sim-to-real switching, free simulator queries, several simulators."""

from __future__ import annotations

import json

import numpy as np
import pytest

import simtune
from simtune import HCIGIBO, SHCIGIBO, SimulatorPrior, make_optimizer, optimize

REAL, SIM = 0, 1


def toy_real(theta: np.ndarray) -> float:
    return float(np.sin(2 * np.pi * theta[0]))


def toy_sim(theta: np.ndarray) -> float:
    return float(np.sin(2 * np.pi * theta[0]) + 0.4 * np.cos(2 * np.pi * theta[0]))


# These tests check the update structure with the published θ* evaluation at every update
# (evaluate_incumbent); the corrected default without it is tested in tests/test_commitment.py.
TOY = {
    "bounds": ([0.0], [1.0]),
    "lengthscale": 0.15,
    "noise": 0.01,
    "seed": 0,
    "evaluate_incumbent": True,
}
TOY_SETTINGS = {
    "corrected": {
        "sim_lengthscale": 0.3,
        "sim_outputscale": 0.2,
        "beta": 5.0,
        "eta": 1.0,
        "commitment": "heuristic",
        "step_halvings": 0,
        "uncommitted": "step",
        "shorter_steps": "eager",
    },
    "reference": {"sim_lengthscale": 0.3, "sim_outputscale": 0.2, "beta": 0.5, "eta": 0.1},
}

CENTRE = np.array([0.7, 0.3])


def bowl_real(theta: np.ndarray) -> float:
    return float(-4 * np.sum((theta - CENTRE) ** 2))


def bowl_sim(theta: np.ndarray) -> float:
    return bowl_real(theta) + 0.3 * float(np.sin(3 * theta[0]))


BOWL = {
    "bounds": ([0, 0], [1, 1]),
    "lengthscale": 0.3,
    "noise": 0.01,
    "eta": 0.2,
    "seed": 0,
    "evaluate_incumbent": True,
}


def _queries_by_update(result):
    updates: dict[int, list] = {}
    for evaluation in result.history:
        updates.setdefault(evaluation.update, []).append(evaluation)
    return updates


@pytest.mark.parametrize("convention", ["corrected", "reference"])
def test_toy_starts_on_simulator_switches_to_robot_and_commits_on_sim_alone(convention) -> None:
    optimizer = SHCIGIBO([0.6], convention=convention, **TOY, **TOY_SETTINGS[convention])
    result = optimize(optimizer, toy_real, sim=toy_sim, budget=8)
    first = _queries_by_update(result)[0]
    assert first[0].source == "real" and first[0].role == "incumbent"
    sources = [e.source for e in first[1:]]
    assert sources[0] == "sim"  # starts on the simulator
    assert "real" in sources  # switches to the robot
    switch = sources.index("real")
    assert all(s == "real" for s in sources[switch:])  # one-way switch within an update
    completed = optimizer.updates[:-1]
    sim_only = [u for u in completed if u.committed and u.queries and "real" not in u.queries]
    assert sim_only  # an update committed on simulator data alone
    assert abs(result.theta[0] - 0.25) < abs(0.6 - 0.25)  # moved towards the maximum
    assert toy_real(result.theta) > toy_real(np.array([0.6]))


def test_simulator_queries_are_not_counted_against_the_budget() -> None:
    optimizer = SHCIGIBO([0.6], **TOY, **TOY_SETTINGS["reference"], convention="reference")
    result = optimize(optimizer, toy_real, sim=toy_sim, budget=6)
    assert result.n_real == 6
    assert result.n_sim > 0
    assert len(result.history) == result.n_real + result.n_sim
    assert result.counts == {"real": 6, "sim": result.n_sim}
    assert result.history[-1].source == "real"  # the run ends on the last counted evaluation


@pytest.mark.parametrize("cap", [0, 3])
def test_sim_query_cap_holds(cap: int) -> None:
    # β = 0 never rejects a simulator candidate and α close to 1 never commits: only the cap
    # stops the simulator phase.
    optimizer = SHCIGIBO(
        [0.6],
        **TOY,
        sim_lengthscale=0.3,
        sim_outputscale=0.2,
        beta=0.0,
        alpha=0.999999,
        max_sim_queries_per_step=cap,
    )
    result = optimize(optimizer, toy_real, sim=toy_sim, budget=6)
    for update, evaluations in _queries_by_update(result).items():
        n_sim = sum(e.source == "sim" for e in evaluations)
        assert n_sim <= cap
        if update < 2:
            assert n_sim == cap
            assert [e.source for e in evaluations] == ["real"] + ["sim"] * cap + ["real"]


def test_default_sim_cap_is_ten_d() -> None:
    optimizer = SHCIGIBO(
        [0.6],
        **TOY,
        sim_lengthscale=0.3,
        sim_outputscale=0.2,
        beta=0.0,
        alpha=0.999999,
    )
    result = optimize(optimizer, toy_real, sim=toy_sim, budget=2)
    assert result.n_sim == 10


def test_zero_sim_cap_reproduces_hci_gibo() -> None:
    common = {"lengthscale": 0.3, "noise": 0.01, "eta": 0.2, "seed": 3, "bounds": BOWL["bounds"]}
    shci = SHCIGIBO(
        np.array([0.4, 0.5]),
        sim_lengthscale=0.4,
        sim_outputscale=0.2,
        max_sim_queries_per_step=0,
        **common,
    )
    hci = HCIGIBO(np.array([0.4, 0.5]), **common)
    a = optimize(shci, bowl_real, sim=bowl_sim, budget=9)
    b = optimize(hci, bowl_real, budget=9)
    assert [e.source for e in a.history] == ["real"] * 9
    for x, y in zip(a.history, b.history, strict=True):
        np.testing.assert_array_equal(x.theta, y.theta)
    np.testing.assert_array_equal(a.theta, b.theta)


def test_two_simulators_cheaper_is_exhausted_first_in_every_update() -> None:
    simulators = {  # given expensive first: the optimizer must reorder by cost
        "good": SimulatorPrior(lengthscale=0.4, outputscale=0.05, cost=5),
        "cheap": SimulatorPrior(lengthscale=0.4, outputscale=0.5, cost=1),
    }
    optimizer = SHCIGIBO(np.array([0.4, 0.5]), simulators=simulators, beta=0.3, **BOWL)
    assert optimizer.simulator_names == ("cheap", "good")
    assert optimizer.sources == ("real", "cheap", "good")

    def good(theta):
        return bowl_real(theta) + 0.1 * float(np.sin(3 * theta[0]))

    def cheap(theta):
        return bowl_real(theta) + 0.5 * float(np.cos(2 * theta[1]))

    result = optimize(optimizer, bowl_real, sims={"cheap": cheap, "good": good}, budget=8)
    rank = {"cheap": 0, "good": 1, "real": 2}
    used = set()
    for evaluations in _queries_by_update(result).values():
        order = [rank[e.source] for e in evaluations if e.role == "query"]
        assert order == sorted(order)
        used |= {e.source for e in evaluations if e.role == "query"}
    assert {"cheap", "good"} <= used


def test_one_simulator_through_simulators_equals_sim_lengthscale_form() -> None:
    kwargs = {**BOWL, "beta": 0.5}
    classic = SHCIGIBO(
        np.array([0.4, 0.5]), sim_lengthscale=0.4, sim_outputscale=0.2, sim_noise=0.02, **kwargs
    )
    mapped = SHCIGIBO(
        np.array([0.4, 0.5]),
        simulators={"sim": SimulatorPrior(lengthscale=0.4, outputscale=0.2, noise=0.02)},
        **kwargs,
    )
    a = optimize(classic, bowl_real, sim=bowl_sim, budget=7)
    b = optimize(mapped, bowl_real, sims={"sim": bowl_sim}, budget=7)
    assert a.n_sim > 0
    assert [(e.id, e.source, e.update, e.role, e.value) for e in a.history] == [
        (e.id, e.source, e.update, e.role, e.value) for e in b.history
    ]
    for x, y in zip(a.history, b.history, strict=True):
        np.testing.assert_array_equal(x.theta, y.theta)
    np.testing.assert_array_equal(a.theta, b.theta)


def _se(x1, x2, lengthscale, outputscale):
    diff = (x1[:, None, :] - x2[None, :, :]) / lengthscale
    return outputscale * np.exp(-0.5 * np.sum(diff**2, -1))


def _brute_force_gi(theta, x, s, candidate, source, noise=0.01, h=1e-5):
    """Tr prior − Tr posterior of ∇f_real(θ) after adding the candidate (gap on source 1)."""
    x = np.vstack([x, candidate[None]])
    s = np.append(s, source)

    def k(a, sa, b, sb):
        return _se(a, b, np.full(2, 0.3), 1.0) + np.outer(sa == SIM, sb == SIM) * _se(
            a, b, np.full(2, 0.4), 0.2
        )

    cross = np.array(
        [
            (
                k((theta + e)[None], np.array([REAL]), x, s)[0]
                - k((theta - e)[None], np.array([REAL]), x, s)[0]
            )
            / (2 * h)
            for e in np.eye(2) * h
        ]
    )
    joint = k(x, s, x, s) + noise * np.eye(len(x))
    return float(np.trace(cross @ np.linalg.solve(joint, cross.T)))


def test_reference_switch_is_beta_over_d_on_consecutive_cumulative_gi() -> None:
    beta, d = 1.0, 2
    optimizer = SHCIGIBO(
        np.array([0.4, 0.5]),
        sim_lengthscale=0.4,
        sim_outputscale=0.2,
        beta=beta,
        convention="reference",
        **BOWL,
    )
    decisions = []
    best_query = optimizer._best_query

    def spy(source):
        best = best_query(source)
        if source != REAL:
            model = optimizer.model
            decisions.append(
                (
                    len(optimizer.history),
                    optimizer.updates[-1].index,
                    best.x.copy(),
                    best.information,
                    model.train_X.numpy().copy(),
                    model.train_source.numpy().copy(),
                    optimizer.theta,
                )
            )
        return best

    optimizer._best_query = spy
    result = optimize(optimizer, bowl_real, sim=bowl_sim, budget=10)
    told = result.history
    previous: dict[int, float] = {}
    kept, rejected, between = 0, 0, 0
    for k, update, x, information, train_x, train_s, theta in decisions:
        expected = _brute_force_gi(theta, train_x, train_s, x, SIM)
        assert information == pytest.approx(expected, rel=1e-5)
        diff = information - previous.get(update, 0.0)
        previous[update] = information
        if k == len(told):
            continue  # the run ended before this decision took effect
        if diff >= beta / d:
            kept += 1
            between += diff < beta
            assert told[k].source == "sim" and told[k].update == update
            np.testing.assert_array_equal(told[k].theta, x)
        else:
            rejected += 1
            assert told[k].source == "real"  # switched; the rejected candidate is not evaluated
            assert not any(e.source == "sim" and np.array_equal(e.theta, x) for e in told)
    assert kept and rejected
    assert between  # a candidate that a threshold of β (not β/d) would have rejected


def test_history_records_source_and_update_index() -> None:
    optimizer = SHCIGIBO(
        np.array([0.4, 0.5]), sim_lengthscale=0.4, sim_outputscale=0.2, beta=0.5, **BOWL
    )
    result = optimize(optimizer, bowl_real, sim=bowl_sim, budget=8)
    updates = [e.update for e in result.history]
    assert updates == sorted(updates)
    for index, evaluations in _queries_by_update(result).items():
        assert evaluations[0].role == "incumbent" and evaluations[0].source == "real"
        np.testing.assert_array_equal(evaluations[0].theta, optimizer.updates[index].theta)
        counts = {}
        for e in evaluations[1:]:
            counts[e.source] = counts.get(e.source, 0) + 1
        if index < len(optimizer.updates) - 1:
            assert counts == optimizer.updates[index].queries
    assert [q.source for q, _ in optimizer.history] == [e.source for e in result.history]
    assert [q.update for q, _ in optimizer.history] == updates
    assert {e.source for e in result.history} == {"real", "sim"}


def test_model_holds_every_source_with_its_noise() -> None:
    optimizer = SHCIGIBO(
        np.array([0.4, 0.5]),
        sim_lengthscale=0.4,
        sim_outputscale=0.2,
        sim_noise=0.05,
        beta=0.5,
        **BOWL,
    )
    result = optimize(optimizer, bowl_real, sim=bowl_sim, budget=5)
    np.testing.assert_array_equal(optimizer.model.noise.numpy(), [0.01, 0.05])
    assert set(optimizer.model.gaps) == {SIM}
    sources = optimizer.model.train_source.numpy()
    assert sorted(sources.tolist()) == sorted(
        [0 if e.source == "real" else 1 for e in result.history]
    )


def test_gap_on_real_places_the_gap_kernel_on_the_robot() -> None:
    optimizer = SHCIGIBO(
        np.array([0.4, 0.5]),
        sim_lengthscale=0.4,
        sim_outputscale=0.2,
        gap_on="real",
        beta=0.5,
        **BOWL,
    )
    assert set(optimizer.model.gaps) == {REAL}
    prior = optimizer.model.gradient_posterior(np.zeros(2)).covariance.numpy()
    np.testing.assert_allclose(prior, np.diag([1 / 0.09 + 0.2 / 0.16] * 2), rtol=1e-12)
    result = optimize(optimizer, bowl_real, sim=bowl_sim, budget=4)
    assert result.n_real == 4


def test_data_window_reference_keeps_all_corrected_keeps_recent_per_source() -> None:
    common = {
        "sim_lengthscale": 0.4,
        "sim_outputscale": 0.2,
        "beta": 0.0,
        "alpha": 0.999999,
        "max_sim_queries_per_step": 4,
        **BOWL,
    }
    reference = SHCIGIBO(np.array([0.4, 0.5]), convention="reference", **common)
    assert reference.window is None
    assert SHCIGIBO(np.array([0.4, 0.5]), **common).window == 5 * 2
    corrected = SHCIGIBO(np.array([0.4, 0.5]), window=3, **common)
    ref = optimize(reference, bowl_real, sim=bowl_sim, budget=4)
    cor = optimize(corrected, bowl_real, sim=bowl_sim, budget=4)
    assert reference.model.n == len(ref.history) == 4 + 4
    sources = corrected.model.train_source.numpy()
    assert (sources == SIM).sum() == 3 and (sources == REAL).sum() == 3
    for source, index in (("sim", SIM), ("real", REAL)):
        recent = [e.theta for e in cor.history if e.source == source][-3:]
        np.testing.assert_array_equal(corrected.model.train_X.numpy()[sources == index], recent)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({}, "needs sim_lengthscale and sim_outputscale"),
        (
            {
                "sim_lengthscale": 0.3,
                "sim_outputscale": 0.2,
                "simulators": {"a": SimulatorPrior(0.3, 0.2)},
            },
            "give either sim_lengthscale",
        ),
        ({"simulators": {}}, "must name at least one simulator"),
        ({"simulators": {"real": SimulatorPrior(0.3, 0.2)}}, "'real' is reserved"),
        ({"simulators": {"a": SimulatorPrior(0.3, 0.2, cost=-1)}}, "negative cost"),
        ({"sim_lengthscale": 0.3, "sim_outputscale": 0.2, "gap_on": "both"}, "gap_on must be"),
        (
            {
                "simulators": {"a": SimulatorPrior(0.3, 0.2), "b": SimulatorPrior(0.3, 0.2)},
                "gap_on": "real",
            },
            "exactly one simulator",
        ),
        (
            {"sim_lengthscale": 0.3, "sim_outputscale": 0.2, "acquisition_box": "global"},
            "needs bounds",
        ),
        (
            {"sim_lengthscale": 0.3, "sim_outputscale": 0.2, "hyperparameters": "map"},
            "hyperparameters='fixed' or 'simulator' only",
        ),
        ({"sim_lengthscale": 0.3, "sim_outputscale": 0.2, "beta": -1.0}, "beta must be"),
        (
            {"sim_lengthscale": 0.3, "sim_outputscale": 0.2, "max_sim_queries_per_step": -1},
            "max_sim_queries_per_step must be >= 0",
        ),
    ],
)
def test_bad_configuration_is_rejected(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        SHCIGIBO(np.zeros(2), lengthscale=0.3, **kwargs)


def test_global_acquisition_box_uses_the_bounds() -> None:
    optimizer = SHCIGIBO(
        np.array([0.4, 0.5]),
        sim_lengthscale=0.4,
        sim_outputscale=0.2,
        acquisition_box="global",
        **{**BOWL, "bounds": ([0, 0], [1, 1])},
    )
    lower, upper = optimizer._box()
    np.testing.assert_array_equal(lower.numpy(), [0, 0])
    np.testing.assert_array_equal(upper.numpy(), [1, 1])
    local = SHCIGIBO(np.array([0.4, 0.5]), sim_lengthscale=0.4, sim_outputscale=0.2, **BOWL)
    lower, upper = local._box()
    np.testing.assert_allclose(lower.numpy(), [0.2, 0.3])
    np.testing.assert_allclose(upper.numpy(), [0.6, 0.7])


def test_an_explicit_acquisition_box_keeps_queries_inside_but_does_not_clip_theta() -> None:
    # f increases without bound along both axes: θ* walks out of [0, 1]² (nothing clips it,
    # as in the published synthetic setting) while every design query stays in the box.
    def f(theta: np.ndarray) -> float:
        return float(np.sum(theta))

    box = (np.zeros(2), np.ones(2))
    optimizer = SHCIGIBO(
        np.full(2, 0.9),
        lengthscale=0.5,
        sim_lengthscale=0.5,
        sim_outputscale=0.1,
        acquisition_box=box,
        eta=0.5,
        seed=0,
    )
    result = simtune.optimize(optimizer, f, sim=f, budget=30)
    queries = [e.theta for e in result.history if e.role == "query"]
    assert queries and all(np.all((q >= 0) & (q <= 1)) for q in queries)
    assert np.any(result.theta > 1.0)
    rebuilt = make_optimizer("s-hci-gibo", **json.loads(json.dumps(optimizer.config())))
    assert simtune.optimize(rebuilt, f, sim=f, budget=30).theta.tolist() == result.theta.tolist()


def test_signatures_show_the_inherited_keywords() -> None:
    import inspect

    hci = inspect.signature(HCIGIBO).parameters
    shci = inspect.signature(SHCIGIBO).parameters
    assert {"lengthscale", "eta", "delta", "convention", "seed"} <= set(hci)
    assert {"alpha", "lipschitz", "lengthscale", "sim_lengthscale", "beta"} <= set(shci)
    assert not any(p.kind is p.VAR_KEYWORD for p in shci.values())
