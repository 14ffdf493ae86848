"""S-HCI-GIBO's SimToReal price rule (issue 30): a simulator query is made while its gain in the
trace of the robot gradient's covariance exceeds `sim_price` times the best robot query's gain.

The oracle of the decision is an independent computation of both gains on the same model
(:class:`~simtune.acquisition.gradient_information.GradientInformation` maximized over a dense
grid), and the rule's defining property, that it has no scale, is checked by scaling the
objective, the simulator and every variance by a power of two (exact in floating point)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from simtune import SHCIGIBO
from simtune.acquisition.gradient_information import GradientInformation

REAL, SIM = 0, 1
CENTRE = np.array([0.62, 0.41])


def real(theta: np.ndarray) -> float:
    return float(np.exp(-np.sum((theta - CENTRE) ** 2) / 0.3))


def sim(theta: np.ndarray) -> float:
    return real(theta) + 0.15 * float(np.sin(4 * theta[0]))


SETTINGS = {
    "bounds": ([0.0, 0.0], [1.0, 1.0]),
    "lengthscale": [0.3, 0.35],
    "outputscale": 1.0,
    "noise": 1e-3,
    "sim_lengthscale": [0.3, 0.35],
    "sim_outputscale": 0.1,
    "seed": 3,
    "num_restarts": 2,
    "raw_samples": 16,
}


def run(asks: int, scale: float = 1.0, **settings: object) -> tuple[SHCIGIBO, list[tuple]]:
    """`asks` queries of S-HCI-GIBO on `scale`·(real, sim), variances scaled by scale² (the price
    rule at 0.01 unless `settings` say otherwise)."""
    config = {**SETTINGS, **({"sim_price": 0.01} if "beta" not in settings else {}), **settings}
    config["outputscale"] = float(config["outputscale"]) * scale**2  # type: ignore[arg-type]
    config["noise"] = float(config["noise"]) * scale**2  # type: ignore[arg-type]
    config["sim_outputscale"] = float(config["sim_outputscale"]) * scale**2  # type: ignore[arg-type]
    optimizer = SHCIGIBO([0.3, 0.7], **config)
    asked = []
    for _ in range(asks):
        query = optimizer.ask()
        asked.append((query.source, query.role, query.update, query.theta.copy()))
        value = real(query.theta) if query.source == "real" else sim(query.theta)
        optimizer.tell(query, scale * value)
    return optimizer, asked


def test_beta_and_sim_price_together_are_refused() -> None:
    with pytest.raises(ValueError, match=r"beta .* or sim_price"):
        SHCIGIBO([0.5, 0.5], **SETTINGS, beta=1.0, sim_price=0.01)


@pytest.mark.parametrize("price", [-0.1, float("nan"), float("inf")])
def test_a_price_that_is_not_a_finite_non_negative_number_is_refused(price: float) -> None:
    with pytest.raises(ValueError, match="sim_price must be a finite price"):
        SHCIGIBO([0.5, 0.5], **SETTINGS, sim_price=price)


def test_the_price_rule_applies_when_a_price_is_given_in_the_corrected_convention() -> None:
    assert SHCIGIBO([0.5, 0.5], **SETTINGS).sim_to_real == "beta"
    assert SHCIGIBO([0.5, 0.5], **SETTINGS, sim_price=0.01).sim_to_real == "price"
    assert SHCIGIBO([0.5, 0.5], **SETTINGS, sim_price=0.01).sim_price == 0.01
    reference = {**SETTINGS, "convention": "reference"}
    assert SHCIGIBO([0.5, 0.5], **reference, sim_price=0.01).sim_to_real == "beta"


def _grid_gain(information: GradientInformation, source: int, box: tuple) -> float:
    """The best gain of one query on `source` over a dense grid of the box (the oracle)."""
    lower, upper = (np.asarray(b, dtype=np.float64) for b in box)
    axes = [np.linspace(lo, hi, 61) for lo, hi in zip(lower, upper, strict=True)]
    grid = torch.tensor(np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 2))
    return float(information.gain(grid, source).max())


@pytest.mark.parametrize("price", [0.05, 0.4])
def test_each_simulator_decision_follows_the_gains_of_a_brute_force_search(price: float) -> None:
    """At every SimToReal decision of a real run, the best simulator and robot gains on the
    optimizer's own model, found by a dense grid instead of its multi-start search: the
    simulator was asked exactly when its gain beat price × the robot's (decisions within the
    search's tolerance of the threshold are not judged)."""
    optimizer = SHCIGIBO([0.3, 0.7], **SETTINGS, sim_price=price)
    decisions = []
    decide = optimizer._keeps_querying

    def recorded(source: int, best: object, previous: float) -> bool:
        keep = decide(source, best, previous)  # the optimizer's own decision
        box = tuple(b.numpy() for b in optimizer._box())
        decisions.append((GradientInformation(optimizer.model, optimizer.theta), box, keep))
        return keep

    optimizer._keeps_querying = recorded  # type: ignore[method-assign]
    for _ in range(24):
        query = optimizer.ask()
        optimizer.tell(query, real(query.theta) if query.source == "real" else sim(query.theta))
    judged = {True: 0, False: 0}
    for information, box, keep in decisions:
        gain_sim = _grid_gain(information, SIM, box)
        gain_real = _grid_gain(information, REAL, box)
        if abs(gain_sim - price * gain_real) <= 0.05 * price * gain_real:
            continue
        assert keep == (gain_sim > price * gain_real)
        judged[keep] += 1
    assert judged[True] >= 1 and judged[False] >= 1, judged


def test_the_price_rule_has_no_scale_and_the_absolute_threshold_has() -> None:
    """Costs × 4 and every variance × 16 (exact in binary floating point): the price rule asks
    the same queries; an absolute β = 0.05 asks others, since the gains grow 16-fold."""
    _, base = run(16)
    _, scaled = run(16, scale=4.0)
    # The same decisions; the values agree to the acquisition search's tolerance (its
    # convergence test is absolute, so the 16-fold gains stop it at other last digits).
    assert [q[:3] for q in scaled] == [q[:3] for q in base]
    np.testing.assert_allclose([q[3] for q in scaled], [q[3] for q in base], atol=1e-3)
    _, beta = run(16, beta=0.05)
    _, beta_scaled = run(16, scale=4.0, beta=0.05)
    assert [q[0] for q in beta_scaled].count("sim") > [q[0] for q in beta].count("sim")


def test_a_free_simulator_is_asked_to_the_cap_and_a_dear_one_never() -> None:
    optimizer, asked = run(20, sim_price=0.0, max_sim_queries_per_step=4)
    per_update: dict[int, int] = {}
    for source, role, update, _ in asked:
        if source == "sim" and role == "query":
            per_update[update] = per_update.get(update, 0) + 1
    assert per_update and max(per_update.values()) == 4
    committed_on_sim = [u for u in optimizer.updates if u.queries.get("real", 0) == 0]
    assert all(
        n == 4 for u, n in per_update.items() if u not in {r.index for r in committed_on_sim}
    )
    _, asked = run(20, sim_price=1e6)
    assert not [q for q in asked if q[0] == "sim" and q[1] == "query"]


def test_each_update_records_why_its_simulator_queries_ended() -> None:
    """ "cap" where the update asked the simulator `max_sim_queries_per_step` times, "committed"
    where it committed on simulator data alone, "sim-to-real" where the test sent it on; the
    reasons survive a snapshot round trip."""
    optimizer, _ = run(20, sim_price=0.0, max_sim_queries_per_step=4)
    finished = [u for u in optimizer.updates if u.step is not None]
    assert finished
    for update in finished:
        n_sim = update.queries.get("sim", 0)
        reason = update.stops.get("sim")
        if update.committed and update.queries.get("real", 0) == 0:
            assert reason == "committed"
        elif n_sim == 4:
            assert reason in ("cap", "committed")
    assert {u.stops.get("sim") for u in finished} & {"cap", "committed"}
    dear, _ = run(12, sim_price=1e6)
    assert all(u.stops.get("sim") == "sim-to-real" for u in dear.updates if u.step is not None)
    state = optimizer.snapshot()
    assert state is not None
    restored = SHCIGIBO([0.3, 0.7], **{**SETTINGS, "sim_price": 0.0, "max_sim_queries_per_step": 4})
    restored.restore(state)
    assert [u.stops for u in restored.updates] == [u.stops for u in optimizer.updates]
