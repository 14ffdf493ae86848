"""simtune: simulation-aided policy tuning (GIBO, HCI-GIBO, S-HCI-GIBO).

The maths core imports torch, numpy and scipy only; plotting, storage back ends, tasks and the
command line are imported on demand.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from simtune.errors import (
    AlreadyToldError,
    CommitmentInfeasibleWarning,
    EvaluationError,
    InvalidValueError,
    OutOfBoundsError,
    ShapeError,
    SimtuneError,
    UnknownQueryError,
)

if TYPE_CHECKING:
    from simtune.acquisition import GradientInformation, gradient_information
    from simtune.hci import CommitmentRule, improvement_probability, lipschitz_heuristic
    from simtune.loop import Evaluation, Result
    from simtune.models import DerivativeGP, MultiSourceDerivativeGP, SEKernel
    from simtune.models.prior import Prior, PriorWarning, fit_prior
    from simtune.optimizers import (
        GIBO,
        HCIGIBO,
        METHODS,
        SHCIGIBO,
        Optimizer,
        Query,
        SimulatorPrior,
        make_optimizer,
    )
    from simtune.storage import Study
    from simtune.storage.run import optimize

__version__ = "0.2.0.dev0"

__all__ = [
    "GIBO",
    "HCIGIBO",
    "METHODS",
    "SHCIGIBO",
    "AlreadyToldError",
    "CommitmentInfeasibleWarning",
    "CommitmentRule",
    "DerivativeGP",
    "Evaluation",
    "EvaluationError",
    "GradientInformation",
    "InvalidValueError",
    "MultiSourceDerivativeGP",
    "Optimizer",
    "OutOfBoundsError",
    "Prior",
    "PriorWarning",
    "Query",
    "Result",
    "SEKernel",
    "ShapeError",
    "SimtuneError",
    "SimulatorPrior",
    "Study",
    "UnknownQueryError",
    "__version__",
    "fit_prior",
    "gradient_information",
    "improvement_probability",
    "lipschitz_heuristic",
    "make_optimizer",
    "optimize",
]


# Where each public name lives: imported on first use, so that `import simtune` (and with it
# `simtune --help` and the commands that need no optimizer) does not pay for torch.
_LAZY = {
    "GradientInformation": "simtune.acquisition",
    "gradient_information": "simtune.acquisition",
    "CommitmentRule": "simtune.hci",
    "improvement_probability": "simtune.hci",
    "lipschitz_heuristic": "simtune.hci",
    "Evaluation": "simtune.loop",
    "Result": "simtune.loop",
    "optimize": "simtune.storage.run",  # in memory, or stored with storage=/study=
    "DerivativeGP": "simtune.models",
    "MultiSourceDerivativeGP": "simtune.models",
    "SEKernel": "simtune.models",
    "Prior": "simtune.models.prior",
    "PriorWarning": "simtune.models.prior",
    "fit_prior": "simtune.models.prior",
    "GIBO": "simtune.optimizers",
    "HCIGIBO": "simtune.optimizers",
    "METHODS": "simtune.optimizers",
    "SHCIGIBO": "simtune.optimizers",
    "Optimizer": "simtune.optimizers",
    "Query": "simtune.optimizers",
    "SimulatorPrior": "simtune.optimizers",
    "make_optimizer": "simtune.optimizers",
    "Study": "simtune.storage",
}


def __getattr__(name: str) -> Any:
    """The public names of the maths core and `simtune.Study`, imported on first use."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'simtune' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
