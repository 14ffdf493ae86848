"""Optimizers with an ask/tell interface: the GIBO family, the paper's baselines and the newer
local-BO peers (MPD, MinUCB, LA-MinUCB)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from simtune.optimizers.base import Observation, Optimizer, Query

if TYPE_CHECKING:
    from simtune.optimizers.ars import ARS, ARSConfig
    from simtune.optimizers.crbo import CRBO, CRBOConfig
    from simtune.optimizers.ei_bo import EIBO, EIBOConfig
    from simtune.optimizers.gibo import GIBO, HCIGIBO, GIBOConfig, HCIGIBOConfig, UpdateRecord
    from simtune.optimizers.les import LES, LESConfig
    from simtune.optimizers.minucb import LAMinUCB, LAMinUCBConfig, MinUCB, MinUCBConfig
    from simtune.optimizers.mpd import MPD, MPDConfig
    from simtune.optimizers.shci_gibo import SHCIGIBO, SHCIGIBOConfig, SimulatorPrior
    from simtune.optimizers.turbo import TuRBO, TuRBOConfig

# The optimizers import torch; the base (Optimizer, Query) does not, so the storage layer's
# commands that never build an optimizer (list, export, undo, ...) stay light.
_LAZY = {
    "ARS": "simtune.optimizers.ars",
    "ARSConfig": "simtune.optimizers.ars",
    "CRBO": "simtune.optimizers.crbo",
    "CRBOConfig": "simtune.optimizers.crbo",
    "EIBO": "simtune.optimizers.ei_bo",
    "EIBOConfig": "simtune.optimizers.ei_bo",
    "GIBO": "simtune.optimizers.gibo",
    "GIBOConfig": "simtune.optimizers.gibo",
    "HCIGIBO": "simtune.optimizers.gibo",
    "HCIGIBOConfig": "simtune.optimizers.gibo",
    "UpdateRecord": "simtune.optimizers.gibo",
    "LES": "simtune.optimizers.les",
    "LESConfig": "simtune.optimizers.les",
    "MinUCB": "simtune.optimizers.minucb",
    "MinUCBConfig": "simtune.optimizers.minucb",
    "LAMinUCB": "simtune.optimizers.minucb",
    "LAMinUCBConfig": "simtune.optimizers.minucb",
    "MPD": "simtune.optimizers.mpd",
    "MPDConfig": "simtune.optimizers.mpd",
    "SHCIGIBO": "simtune.optimizers.shci_gibo",
    "SHCIGIBOConfig": "simtune.optimizers.shci_gibo",
    "SimulatorPrior": "simtune.optimizers.shci_gibo",
    "TuRBO": "simtune.optimizers.turbo",
    "TuRBOConfig": "simtune.optimizers.turbo",
}


def _registry() -> dict[str, type[Optimizer]]:
    from simtune.optimizers.ars import ARS
    from simtune.optimizers.crbo import CRBO
    from simtune.optimizers.ei_bo import EIBO
    from simtune.optimizers.gibo import GIBO, HCIGIBO
    from simtune.optimizers.les import LES
    from simtune.optimizers.minucb import LAMinUCB, MinUCB
    from simtune.optimizers.mpd import MPD
    from simtune.optimizers.shci_gibo import SHCIGIBO
    from simtune.optimizers.turbo import TuRBO

    return {
        "gibo": GIBO,
        "hci-gibo": HCIGIBO,
        "s-hci-gibo": SHCIGIBO,
        "ars": ARS,
        "ei-bo": EIBO,
        "crbo": CRBO,
        "turbo": TuRBO,
        "les": LES,
        "mpd": MPD,
        "minucb": MinUCB,
        "la-minucb": LAMinUCB,
    }


def __getattr__(name: str) -> Any:
    """`METHODS` and the optimizer classes, imported on first use."""
    if name == "METHODS":
        value: Any = _registry()
    elif name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
    else:
        raise AttributeError(f"module 'simtune.optimizers' has no attribute {name!r}")
    globals()[name] = value
    return value


def make_optimizer(method: str, **config: Any) -> Optimizer:
    """An optimizer by registry name (see `METHODS`), e.g. `make_optimizer("hci-gibo", ...)`."""
    methods: dict[str, type[Optimizer]] = globals().get("METHODS") or __getattr__("METHODS")
    try:
        cls = methods[method]
    except KeyError:
        raise ValueError(f"unknown method {method!r}; choose from {sorted(methods)}") from None
    return cls(**config)


__all__ = [
    "ARS",
    "CRBO",
    "EIBO",
    "GIBO",
    "HCIGIBO",
    "LES",
    "METHODS",
    "MPD",
    "SHCIGIBO",
    "ARSConfig",
    "CRBOConfig",
    "EIBOConfig",
    "GIBOConfig",
    "HCIGIBOConfig",
    "LAMinUCB",
    "LAMinUCBConfig",
    "LESConfig",
    "MPDConfig",
    "MinUCB",
    "MinUCBConfig",
    "Observation",
    "Optimizer",
    "Query",
    "SHCIGIBOConfig",
    "SimulatorPrior",
    "TuRBO",
    "TuRBOConfig",
    "UpdateRecord",
    "make_optimizer",
]
