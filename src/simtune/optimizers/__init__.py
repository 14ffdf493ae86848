"""Optimizers with an ask/tell interface: the GIBO family, the paper's baselines and the newer
local-BO peers (MPD, MinUCB, LA-MinUCB).

Build one by registry name with :func:`make_optimizer` (or call its class, e.g.
`simtune.HCIGIBO(x0, ...)`): `make_optimizer(method, **config)`, where `config` is x0 and the
method's keywords, the same mapping that `Optimizer.config()` returns and a study stores.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from simtune.optimizers.base import Observation as Observation
from simtune.optimizers.base import Optimizer as Optimizer
from simtune.optimizers.base import OptimizerConfig as OptimizerConfig
from simtune.optimizers.base import Query as Query

if TYPE_CHECKING:  # the names of _LAZY, for type checkers (tests/optimizers check they agree)
    from simtune.optimizers.ars import ARS as ARS
    from simtune.optimizers.ars import ARSConfig as ARSConfig
    from simtune.optimizers.crbo import CRBO as CRBO
    from simtune.optimizers.crbo import CRBOConfig as CRBOConfig
    from simtune.optimizers.ei_bo import EIBO as EIBO
    from simtune.optimizers.ei_bo import EIBOConfig as EIBOConfig
    from simtune.optimizers.gibo import GIBO as GIBO
    from simtune.optimizers.gibo import HCIGIBO as HCIGIBO
    from simtune.optimizers.gibo import GIBOConfig as GIBOConfig
    from simtune.optimizers.gibo import HCIGIBOConfig as HCIGIBOConfig
    from simtune.optimizers.gibo import UpdateRecord as UpdateRecord
    from simtune.optimizers.les import LES as LES
    from simtune.optimizers.les import LESConfig as LESConfig
    from simtune.optimizers.minucb import LAMinUCB as LAMinUCB
    from simtune.optimizers.minucb import LAMinUCBConfig as LAMinUCBConfig
    from simtune.optimizers.minucb import MinUCB as MinUCB
    from simtune.optimizers.minucb import MinUCBConfig as MinUCBConfig
    from simtune.optimizers.mpd import MPD as MPD
    from simtune.optimizers.mpd import MPDConfig as MPDConfig
    from simtune.optimizers.shci_gibo import SHCIGIBO as SHCIGIBO
    from simtune.optimizers.shci_gibo import SHCIGIBOConfig as SHCIGIBOConfig
    from simtune.optimizers.shci_gibo import SimulatorPrior as SimulatorPrior
    from simtune.optimizers.turbo import TuRBO as TuRBO
    from simtune.optimizers.turbo import TuRBOConfig as TuRBOConfig

    METHODS: dict[str, type[Optimizer]]

#: The method registry, written once: registry name -> (module of simtune.optimizers, class).
#: `METHODS`, `METHOD_NAMES` (the command line's choices), the lazy imports and `__all__`
#: derive from it; each class's configuration is `<class>Config` in the same module.
REGISTRY: dict[str, tuple[str, str]] = {
    "gibo": ("gibo", "GIBO"),
    "hci-gibo": ("gibo", "HCIGIBO"),
    "s-hci-gibo": ("shci_gibo", "SHCIGIBO"),
    "ars": ("ars", "ARS"),
    "ei-bo": ("ei_bo", "EIBO"),
    "crbo": ("crbo", "CRBO"),
    "turbo": ("turbo", "TuRBO"),
    "les": ("les", "LES"),
    "mpd": ("mpd", "MPD"),
    "minucb": ("minucb", "MinUCB"),
    "la-minucb": ("minucb", "LAMinUCB"),
}
#: The registered method names, in registry order (no import of torch needed).
METHOD_NAMES = tuple(REGISTRY)
# Public names of the optimizer modules besides the classes and their configurations.
_OTHERS = {"UpdateRecord": "gibo", "SimulatorPrior": "shci_gibo"}

# The optimizers import torch; the base (Optimizer, Query) does not, so the storage layer's
# commands that never build an optimizer (list, export, undo, ...) stay light.
_LAZY = {
    **{name: module for module, cls in REGISTRY.values() for name in (cls, f"{cls}Config")},
    **_OTHERS,
}

__all__ = sorted(
    [
        *_LAZY,
        "METHODS",
        "METHOD_NAMES",
        "REGISTRY",
        "Observation",
        "Optimizer",
        "OptimizerConfig",
        "Query",
        "make_optimizer",
    ]
)


def __getattr__(name: str) -> Any:
    """`METHODS` (registry name -> class) and the optimizer classes, imported on first use."""
    if name == "METHODS":
        value: Any = {
            method: getattr(importlib.import_module(f"{__name__}.{module}"), cls)
            for method, (module, cls) in REGISTRY.items()
        }
    elif name in _LAZY:
        value = getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


def make_optimizer(method: str, /, **config: Any) -> Optimizer:
    """A fresh optimizer of registry name `method` (see `REGISTRY`) and configuration `config`.

    `config` is x0 and the method's keywords: `make_optimizer("hci-gibo", x0=[0.5, 0.5],
    lengthscale=0.3)` is `HCIGIBO([0.5, 0.5], lengthscale=0.3)`, and
    `make_optimizer(optimizer.method, **optimizer.config())` rebuilds `optimizer` unused.

    Raises:
        ValueError: `method` is not registered (the message lists the registered names).
        TypeError: a key the method does not read, or a missing required one (the message
            names the key, the method and the keys it accepts).
    """
    if method not in REGISTRY:
        raise ValueError(f"unknown method {method!r}; choose from {list(METHOD_NAMES)}")
    methods: dict[str, type[Optimizer]] = globals().get("METHODS") or __getattr__("METHODS")
    return methods[method](**config)
