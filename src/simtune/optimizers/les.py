"""Local entropy search (LES; Stenger, Lindicke, von Rohr and Trimpe, ICLR 2026), ask/tell.

LES targets the solution that a local optimizer started at the incumbent x* would reach:

    x* = the evaluated point with the highest posterior mean
    L posterior sample paths f̃_ℓ (Matheron), each ascended from x* by P Adam steps; K support
        points S_ℓ subsampled along each ascent sequence
    α(x) = H[y(x) | D] − (1/L) Σ_ℓ H[y(x) | D ∪ {(s, f̃_ℓ(s)) : s ∈ S_ℓ}]   (mutual information)
    x_{t+1} = argmax_{x ∈ S_1 ∪ … ∪ S_L} α(x)          (query="support", the default)
    x_{t+1} = argmax_{x ∈ bounds} α(x)                 (query="continuous")

The support-point rule is the one of the LES paper's code (`Local_bo.optimize_acquisition_function`,
method "best_entropy_pt", the only one implemented there: α is evaluated at the sequence points
and the best is queried). The paths, their ascent and the
subsampling are BoTorch's (`botorch_community.acquisition.LocalEntropySearch`, with its random
draws, on a `SingleTaskGP` with the known hyperparameters); α is computed in closed form from
simtune's GP (:class:`~simtune.acquisition.local_entropy.LocalEntropy`, equal to the library's
`forward` to 1e-9, including its observation noise), so the library's fantasy models are not
built. query="continuous" is the earlier simtune rule: the library's acquisition, unchanged,
maximized by multi-start L-BFGS-B (num_restarts from raw_samples); a study stored before the
`query` argument existed replays with it (`LEGACY_DEFAULTS`).

Compute (one core of a busy 2-core CPU, d = 52). The continuous rule took 397 s per
200-evaluation job on average (docs/figures/synthetic/bo-baselines/time.md) with L = 16, P = 32,
K = 4 and 3 restarts from 32 raw samples. The support rule
needs one batched evaluation of α per decision; the cost is the path ascent. The library defaults
(L = P = 128 Adam steps of 0.01, K = 8) take 1.8 s of CPU per decision already with 20
observations; simtune defaults to L = 24 paths, P = 32 Adam steps of 0.02 (the same maximal path
length as 64 steps of 0.01) and K = 8 support points per path. All settings are constructor
arguments. The decision runs with torch on one thread (`decision_threads(torch_intra_op=True)`).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from simtune.acquisition.local_entropy import LocalEntropy
from simtune.models.kernels import DTYPE
from simtune.optimizers.gp_baseline import BoundedGPBaselineConfig, GPBaseline
from simtune.threads import decision_threads

logger = logging.getLogger(__name__)

#: The query rules of LES (the `query` argument).
QUERY_RULES = ("support", "continuous")


@dataclass(frozen=True, kw_only=True)
class LESConfig(BoundedGPBaselineConfig):
    """The keyword arguments of :class:`LES` (see there), validated."""

    optimizer: ClassVar[str] = "LES"
    num_path_samples: int = 24
    num_descent_steps: int = 32
    learning_rate: float = 0.02
    sequence_subsample_size: int = 8
    query: str = "support"
    num_restarts: int = 3
    raw_samples: int = 32

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.query not in QUERY_RULES:
            raise ValueError(f"query must be one of {QUERY_RULES}, got {self.query!r}")
        counts = {
            "num_path_samples": self.num_path_samples,
            "num_descent_steps": self.num_descent_steps,
            "sequence_subsample_size": self.sequence_subsample_size,
        }
        for name, value in counts.items():
            if int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value!r}")
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate!r}")


class LES(GPBaseline):
    """Local entropy search around the best-posterior-mean point, ask/tell.

    The recommendation `theta` is the incumbent x*: the evaluated point with the highest
    posterior mean (x0 before any data).

    The keywords `x0`, `lengthscale`, `outputscale`, `noise`, `mean`, `hyperparameters`,
    `hyperpriors`, `direction` are those of every GP baseline (:class:`GPBaseline`). Its own
    keywords, and the shared ones that mean more here:

    Args:
        bounds: `(lower, upper)` search box (required; the paths are clamped to it).
        num_path_samples: L, posterior sample paths.
        num_descent_steps: P, Adam ascent steps per path.
        learning_rate: Adam step size of the path ascent.
        sequence_subsample_size: support points kept per path (conditioning size).
        query: "support" (default): the query is the support point with the largest α (the
            rule of the LES paper's code); "continuous": α maximized over the whole box by
            multi-start L-BFGS-B (simtune before this option; uses num_restarts, raw_samples).
        num_restarts: L-BFGS-B starts for α (query="continuous" only).
        raw_samples: Sobol raw samples for α (query="continuous" only).
        seed: seed of the paths and raw samples.
    """

    method = "les"
    Config = LESConfig

    #: A configuration stored before the `query` argument existed was recorded with the
    #: continuous maximization (:meth:`GPBaseline.from_config` fills it in).
    LEGACY_DEFAULTS: ClassVar[dict[str, Any]] = {"query": "continuous"}

    def _start(self, x0: Any, config: LESConfig) -> None:
        super()._start(x0, config)
        c = config
        self.num_path_samples = int(c.num_path_samples)
        self.num_descent_steps = int(c.num_descent_steps)
        self.learning_rate = float(c.learning_rate)
        self.sequence_subsample_size = int(c.sequence_subsample_size)
        self.query = c.query

    @property
    def theta(self) -> np.ndarray:
        return self._best_mean_point()

    def _library_arguments(self, incumbent: torch.Tensor, lower: Any, upper: Any) -> dict:
        """The keyword arguments of BoTorch's `LocalEntropySearch` for this decision."""
        return {
            "x_incumbent": incumbent,
            "num_path_samples": self.num_path_samples,
            "num_descent_steps": self.num_descent_steps,
            "learning_rate": self.learning_rate,
            "bounds": torch.stack([lower, upper]),
            "sequence_subsample_size": self.sequence_subsample_size,
        }

    def _next_point(self) -> np.ndarray:
        """The LES query for the sequences started at the incumbent (see `query`)."""
        from botorch.utils.sampling import manual_seed

        lower, upper = self._box()
        # Clipped: a point told as run (`tell(theta=...)`) may lie outside the bounds.
        incumbent = torch.minimum(
            torch.maximum(torch.as_tensor(self._best_mean_point(), dtype=DTYPE), lower), upper
        )
        arguments = self._library_arguments(incumbent, lower, upper)
        with decision_threads(torch_intra_op=True):
            # The paths and the support subsampling draw from torch's global generator; a
            # forked, seeded generator keeps the run reproducible and the caller's state intact.
            seed = int(self.rng.integers(2**31 - 1))
            if self.query == "support":
                with manual_seed(seed):
                    sampler = _sequence_sampler()(self._botorch_model(), **arguments)
                support = torch.stack(sampler.sequence_X_per_path).detach()  # L x K x d
                candidates = support.reshape(-1, self.dim)
                with torch.no_grad():
                    values = LocalEntropy(self.model, support)(candidates)
                index = int(torch.argmax(values))
                x, information = candidates[index].numpy().copy(), float(values[index])
            else:
                from botorch_community.acquisition import LocalEntropySearch

                with manual_seed(seed):
                    acquisition = LocalEntropySearch(self._botorch_model(), **arguments)
                x, information = self._maximize_botorch(acquisition, lower, upper)
        logger.debug("LES: incumbent %s, information %.4g", incumbent.tolist(), information)
        return x


@functools.cache
def _sequence_sampler() -> type:
    """BoTorch's `LocalEntropySearch`, reduced to its sampling of the support points (made on
    first use: botorch_community is imported only when LES decides)."""
    from botorch_community.acquisition import LocalEntropySearch

    class SequenceSampler(LocalEntropySearch):
        """`LocalEntropySearch` without its fantasy models (:class:`LocalEntropy` computes α):
        the paths, their ascent and the subsampling, with the library's random draws."""

        def _build_conditioned_models(self) -> None:
            x, _ = self._generate_pathwise_sequences()
            self.sequence_X_per_path = list(x.unbind(dim=0))

    return SequenceSampler
