"""The per-method configurations (GIBOConfig and its subclasses, the baselines' configs), the
registry and the one builder by name (`make_optimizer`).

Oracles: the constructors' signatures (the fields are their keyword arguments, with the same
defaults), the constructors themselves (same validation messages, same `config()`, same
queries), dataclass semantics (frozen), and for a keyword a method refuses as unused, the
queries of the method with that attribute changed (the same).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import simtune.optimizers
from simtune.optimizers import (
    ARS,
    CRBO,
    EIBO,
    GIBO,
    HCIGIBO,
    LES,
    METHOD_NAMES,
    METHODS,
    MPD,
    REGISTRY,
    SHCIGIBO,
    LAMinUCB,
    MinUCB,
    TuRBO,
    make_optimizer,
)
from simtune.optimizers.gibo import GIBOConfig, HCIGIBOConfig
from simtune.optimizers.minucb import MinUCBConfig
from simtune.optimizers.mpd import MPDConfig
from simtune.optimizers.shci_gibo import SHCIGIBOConfig, SimulatorPrior

FAMILY = [GIBO, HCIGIBO, SHCIGIBO, MPD, MinUCB, LAMinUCB]
BOUNDS = ([0.0, 0.0], [1.0, 1.0])
BASELINES: dict[type, dict[str, Any]] = {
    ARS: {"nu": 0.1, "step_size": 0.05},
    EIBO: {"bounds": BOUNDS, "lengthscale": 0.3},
    CRBO: {"lengthscale": 0.3, "gamma": 0.7},
    TuRBO: {"bounds": BOUNDS, "lengthscale": 0.3, "n_candidates": 64},
    LES: {"bounds": BOUNDS, "lengthscale": 0.3, "num_path_samples": 2, "num_descent_steps": 2},
}
SETTINGS: dict[type, dict[str, Any]] = {
    GIBO: {"lengthscale": 0.3, "eta": {0: 0.2, 2: 0.1}},
    HCIGIBO: {"lengthscale": [0.3, 0.2], "commitment": "lipschitz", "step_halvings": 2},
    SHCIGIBO: {"lengthscale": 0.3, "sim_lengthscale": 0.3, "sim_outputscale": 0.1, "beta": 0.2},
    MPD: {"lengthscale": 0.3, "threshold": 0.7},
    MinUCB: {"lengthscale": 0.3, "beta": 2.0},
    LAMinUCB: {"lengthscale": 0.3, "mean": "first"},
}


def objective(theta: np.ndarray) -> float:
    return float(-np.sum((theta - 0.3) ** 2))


def queries(optimizer: Any, n: int = 8) -> list[tuple[str, list[float]]]:
    asked = []
    for _ in range(n):
        query = optimizer.ask()
        asked.append((query.source, query.theta.tolist()))
        optimizer.tell(query, objective(query.theta))
    return asked


def test_every_registered_method_has_a_config_class() -> None:
    assert all(cls.Config is not None for cls in METHODS.values())
    assert len({cls.Config for cls in METHODS.values()}) == len(METHODS)


def test_the_registry_table_is_the_one_source_of_the_names() -> None:
    assert list(METHODS) == list(METHOD_NAMES) == list(REGISTRY)
    for name, (module, class_name) in REGISTRY.items():
        cls = METHODS[name]
        assert cls.method == name and cls.__name__ == class_name
        assert cls.__module__ == f"simtune.optimizers.{module}"
        # The configuration is `<class>Config` of the same module, exported by that name.
        assert cls.Config is getattr(simtune.optimizers, f"{class_name}Config")
        assert getattr(simtune.optimizers, class_name) is cls
    for name in simtune.optimizers.__all__:
        assert getattr(simtune.optimizers, name) is not None
    # The imports that type checkers read name exactly the lazily imported names.
    source = Path(simtune.optimizers.__file__).read_text(encoding="utf-8")
    checked = next(
        node
        for node in ast.parse(source).body
        if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING"
    )
    imported = {
        a.name for node in checked.body if isinstance(node, ast.ImportFrom) for a in node.names
    }
    assert imported == set(simtune.optimizers._LAZY)


def test_make_optimizer_refuses_an_unknown_method_listing_the_registered_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown method 'bo'; choose from \['gibo', 'hci-gibo'"):
        make_optimizer("bo", x0=[0.5], lengthscale=0.3)


@pytest.mark.parametrize("cls", list(METHODS.values()), ids=list(METHODS))
def test_the_fields_are_the_constructor_keywords_with_their_defaults(cls: type) -> None:
    parameters = inspect.signature(cls).parameters
    keywords = {name: p.default for name, p in parameters.items() if p.kind is p.KEYWORD_ONLY}
    fields = {
        f.name: inspect.Parameter.empty if f.default is dataclasses.MISSING else f.default
        for f in dataclasses.fields(cls.Config)
        if f.init  # the unused ones are refused (below)
    }
    assert next(iter(parameters)) == "x0"
    assert fields == keywords
    assert not any(p.kind is p.VAR_KEYWORD for p in parameters.values())


def test_the_configurations_inherit_along_the_family() -> None:
    assert issubclass(SHCIGIBOConfig, HCIGIBOConfig)
    assert issubclass(HCIGIBOConfig, GIBOConfig)
    assert issubclass(MPDConfig, GIBOConfig) and issubclass(MinUCBConfig, GIBOConfig)
    assert LAMinUCB.Config is not MinUCB.Config and issubclass(LAMinUCB.Config, MinUCBConfig)


@pytest.mark.parametrize("cls", [*FAMILY, *BASELINES], ids=lambda cls: cls.method)
def test_make_optimizer_by_name_and_from_config_is_the_constructed_one(cls: type) -> None:
    x0, settings = [0.5, 0.4], {**SETTINGS, **BASELINES}[cls]
    n = 8 if cls in FAMILY else 3
    constructed = cls(x0, **settings)
    named = make_optimizer(cls.method, x0=x0, **settings)
    rebuilt = make_optimizer(cls.method, **constructed.config())
    assert type(named) is cls and type(rebuilt) is cls
    # The stored configuration keeps the constructor's order (x0 first, as the signature).
    assert list(constructed.config()) == ["x0", *cls.Config.names()]
    assert named.config() == constructed.config() == rebuilt.config()
    assert queries(named, n) == queries(constructed, n) == queries(rebuilt, n)


def test_the_stored_configuration_keeps_the_given_values() -> None:
    simulators = {
        "slow": SimulatorPrior([0.3, 0.2], 0.1, cost=2.0),
        "fast": {"lengthscale": 0.2, "outputscale": 1, "cost": 1.0},
    }
    optimizer = SHCIGIBO(np.array([0.5, 0.4]), lengthscale=0.3, simulators=simulators)
    stored = optimizer.config()
    assert stored["x0"] == [0.5, 0.4] and stored["lengthscale"] == 0.3
    assert list(stored["simulators"]) == ["slow", "fast"]  # as given; the model sorts by cost
    assert stored["simulators"]["fast"] == {
        "lengthscale": 0.2,
        "outputscale": 1.0,
        "noise": None,
        "cost": 1.0,
    }
    assert optimizer.simulator_names == ("fast", "slow")


@pytest.mark.parametrize(
    ("config", "settings", "error", "message"),
    [
        (GIBOConfig, {"lengthscale": 0.3, "eta": -1}, ValueError, "eta must be a positive"),
        (GIBOConfig, {"lengthscale": 0.3, "convention": "x"}, ValueError, "convention must be"),
        (GIBOConfig, {}, TypeError, "GIBO needs lengthscale"),
        (GIBOConfig, {"lengthscale": 0.3, "direction": "up"}, ValueError, "direction must be"),
        (GIBOConfig, {"lengthscale": 0.3, "seed": -1}, ValueError, "seed must be a non-negative"),
        (GIBOConfig, {"lengthscale": 0.3, "window": 0}, ValueError, "window must be a positive"),
        (
            GIBOConfig,
            {"lengthscale": 0.3, "convention": "reference", "evaluate_incumbent": False},
            ValueError,
            "evaluate_incumbent=False needs convention='corrected'",
        ),
        (HCIGIBOConfig, {"lengthscale": 0.3, "alpha": 1.5}, ValueError, "alpha must lie in"),
        (
            HCIGIBOConfig,
            {"lengthscale": 0.3, "max_free_updates": -1},
            ValueError,
            "max_free_updates must be >= 0",
        ),
        (
            HCIGIBOConfig,
            {"lengthscale": 0.3, "convention": "reference", "step_halvings": 2},
            ValueError,
            "step_halvings must be >= 0 (and 0 with convention='reference'), got 2",
        ),
        (HCIGIBOConfig, {}, TypeError, "HCIGIBO needs lengthscale"),
        (SHCIGIBOConfig, {"lengthscale": 0.3}, ValueError, "needs sim_lengthscale"),
        (
            SHCIGIBOConfig,
            {"lengthscale": 0.3, "sim_lengthscale": 0.3, "sim_outputscale": 0.1, "beta": -1},
            ValueError,
            "beta must be non-negative",
        ),
        (
            SHCIGIBOConfig,
            {"lengthscale": 0.3, "sim_lengthscale": 0.3, "sim_outputscale": 0.1, "alpha": 2},
            ValueError,
            "alpha must lie in",
        ),
        (MPDConfig, {"lengthscale": 0.3, "threshold": 0.2}, ValueError, "threshold must lie in"),
        (MinUCBConfig, {"lengthscale": 0.3, "beta": 0}, ValueError, "beta must be a positive"),
        (ARS.Config, {"nu": -1.0}, ValueError, "nu must be a positive perturbation scale"),
        (ARS.Config, {"nu": 0.1, "num_directions": 0}, ValueError, "num_directions must be >= 1"),
        (
            EIBO.Config,
            {"bounds": None, "lengthscale": 0.3},
            ValueError,
            "EIBO searches inside bounds",
        ),
        (
            EIBO.Config,
            {"bounds": BOUNDS, "lengthscale": 0.3, "noise": 0.0},
            ValueError,
            "noise must be a positive finite variance",
        ),
        (
            LES.Config,
            {"bounds": BOUNDS, "lengthscale": 0.3, "raw_samples": 0},
            ValueError,
            "num_restarts and raw_samples must be >= 1",
        ),
        (CRBO.Config, {"lengthscale": 0.3, "gamma": 1.0}, ValueError, "gamma must lie in (0, 1)"),
        (
            TuRBO.Config,
            {"bounds": BOUNDS, "lengthscale": 0.3, "sampler": "x"},
            ValueError,
            "sampler must be one of",
        ),
        (
            TuRBO.Config,
            {"bounds": BOUNDS, "lengthscale": 0.3, "direction": "up"},
            ValueError,
            "direction must be",
        ),
    ],
)
def test_a_config_refuses_what_its_constructor_refuses(
    config: type, settings: dict[str, Any], error: type, message: str
) -> None:
    with pytest.raises(error, match=message.replace("(", r"\(").replace(")", r"\)")) as raised:
        config(**settings)
    cls = next(c for c in METHODS.values() if c.Config is config)
    with pytest.raises(error) as again:
        cls([0.5, 0.4], **settings)
    assert str(again.value) == str(raised.value)


def test_a_config_is_frozen_and_replace_validates() -> None:
    config = HCIGIBOConfig(lengthscale=0.3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.alpha = 0.5  # type: ignore[misc]
    assert dataclasses.replace(config, alpha=0.9).alpha == 0.9
    with pytest.raises(ValueError, match="alpha must lie in"):
        dataclasses.replace(config, alpha=1.0)


def test_the_defaults_that_depend_on_the_convention_are_resolved_by_the_config() -> None:
    corrected = HCIGIBOConfig(lengthscale=0.3)
    reference = HCIGIBOConfig(lengthscale=0.3, convention="reference")
    assert (corrected.rule, corrected.resolved_step_halvings) == ("marginal", 3)
    assert (reference.rule, reference.resolved_step_halvings) == ("heuristic", 0)
    assert (corrected.resolved_uncommitted, reference.resolved_uncommitted) == ("best", "step")
    assert (corrected.incumbent_evaluated, reference.incumbent_evaluated) == (False, True)
    assert GIBOConfig(lengthscale=0.3).incumbent_evaluated is True
    optimizer = HCIGIBO([0.5], lengthscale=0.3)
    assert (optimizer.step_halvings, optimizer.evaluate_incumbent) == (3, False)


def test_the_simulator_hooks_read_the_config_during_gibos_setup() -> None:
    # GIBO's setup builds the model through S-HCI-GIBO's hooks (window, sources, gap kernel):
    # they see the configuration, so gap_on="real" and the reference window hold from the start.
    optimizer = SHCIGIBO(
        [0.5, 0.4],
        lengthscale=0.3,
        sim_lengthscale=0.2,
        sim_outputscale=0.05,
        gap_on="real",
        convention="reference",
    )
    assert optimizer.window is None
    assert list(optimizer.model.gaps) == [0]
    assert optimizer.model.n_sources == 2 and optimizer.source_names == ["real", "sim"]


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_a_misspelled_keyword_is_refused_naming_the_method_and_the_accepted_keys(
    method: str,
) -> None:
    cls = METHODS[method]
    accepted = ["x0", *cls.Config.names()]
    for build in (
        lambda: cls([0.5, 0.4], lenghtscale=0.3),
        lambda: make_optimizer(method, x0=[0.5, 0.4], lenghtscale=0.3),
    ):
        with pytest.raises(TypeError) as raised:
            build()
        message = str(raised.value)
        assert message.startswith(f"{cls.__name__}() got unexpected keyword arguments")
        assert "'lenghtscale'" in message and f"method {method!r} takes" in message
        assert str(accepted[1:]) in message


#: The keywords a method inherits but never reads, which it therefore refuses.
UNUSED = {
    "mpd": {"eta", "normalize_step"},
    "minucb": {"eta", "normalize_step"},
    "la-minucb": {"eta", "normalize_step"},
}


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_a_config_accepts_only_the_keys_its_method_reads(method: str) -> None:
    cls = METHODS[method]
    assert set(cls.Config.unused()) == UNUSED.get(method, set())
    for key in UNUSED.get(method, ()):
        assert key not in cls.Config.names() and key not in inspect.signature(cls).parameters
        with pytest.raises(TypeError, match=rf"\['{key}'\] \({key}: the step is "):
            make_optimizer(method, x0=[0.5, 0.4], lengthscale=0.3, **{key: 0.1})
        with pytest.raises(TypeError, match=key):
            cls.Config(lengthscale=0.3, **{key: 0.1})
        assert key not in cls([0.5, 0.4], lengthscale=0.3).config()


@pytest.mark.parametrize("cls", [MPD, MinUCB, LAMinUCB], ids=lambda cls: cls.method)
def test_the_refused_step_keys_never_changed_a_query(cls: type) -> None:
    # The oracle for "unused": the state GIBO's step would read from eta and normalize_step,
    # changed after construction, leaves every query as it was.
    default = cls([0.5, 0.4], lengthscale=0.3)
    changed = cls([0.5, 0.4], lengthscale=0.3)
    changed.eta_schedule, changed.normalize_step = {0: 0.05, 1: 0.9}, False
    assert queries(changed, 6) == queries(default, 6)


def test_a_missing_required_keyword_is_refused_naming_it() -> None:
    with pytest.raises(TypeError, match=r"EIBO\(\) missing required keyword arguments \['bounds'"):
        EIBO([0.5, 0.4], lengthscale=0.3)
    with pytest.raises(TypeError, match=r"ARS\(\) missing required keyword arguments \['nu'\]"):
        ARS([0.5, 0.4])


def test_x0_may_be_given_by_name_and_the_signature_binds_like_the_constructor() -> None:
    by_name = HCIGIBO(x0=[0.5, 0.4], lengthscale=0.3)
    assert by_name.config() == HCIGIBO([0.5, 0.4], lengthscale=0.3).config()
    signature = inspect.signature(HCIGIBO)
    bound = signature.bind([0.5, 0.4], lengthscale=0.3)
    assert bound.arguments == {"x0": [0.5, 0.4], "lengthscale": 0.3}
    with pytest.raises(TypeError):
        signature.bind([0.5, 0.4], 0.3)  # keywords only, as the constructor


def test_a_subclass_with_its_own_constructor_is_inspected_as_written() -> None:
    class Fixed(HCIGIBO):
        def __init__(self, x0: Any, *, width: float) -> None:
            super().__init__(x0, lengthscale=width)

    assert list(inspect.signature(Fixed).parameters) == ["x0", "width"]
    assert Fixed([0.5, 0.4], width=0.3).config()["lengthscale"] == 0.3

    class Quieter(HCIGIBO):  # no constructor, no Config: the parent's keywords
        pass

    assert inspect.signature(Quieter) == inspect.signature(HCIGIBO)
