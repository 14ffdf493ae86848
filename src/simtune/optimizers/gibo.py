"""GIBO and HCI-GIBO (paper Algorithm 1): local gradient search with gradient information.

One policy update (`_update`):
    1. evaluate the current guess θ* on the robot (counted, as in the published code; optional
       in the corrected convention, `evaluate_incumbent`);
    2. optionally refit the kernel hyperparameters (MAP);
    3. query the most informative points for ∇f(θ*) until the commitment holds or the cap is hit
       (GIBO has no commitment rule: always `max_queries_per_step` queries);
    4. step θ* ← θ* + η·d with d = l ⊙ μ'/‖μ'‖ (normalized) or d = μ'; corrected HCI-GIBO takes
       the longest of η, η/2, … (`step_halvings`) whose step commits.

HCI-GIBO is GIBO with a :class:`~simtune.hci.CommitmentRule`; S-HCI-GIBO
(:mod:`simtune.optimizers.shci_gibo`) adds simulators to the model and a source plan to step 3.
Their settings are frozen dataclasses along the same line (`GIBOConfig` → `HCIGIBOConfig` →
`SHCIGIBOConfig`); every constructor makes its configuration and builds from it (`_start`), so
a hook that GIBO's setup calls reads the configuration, never state a subclass has yet to set.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, ClassVar, TypedDict, cast

import numpy as np
import torch

from simtune.acquisition.gradient_information import GradientInformation
from simtune.acquisition.optimize import Maximum, maximize
from simtune.hci import CONVENTIONS, CommitmentRule, Convention, Rule
from simtune.models.fitting import hyperpriors_of
from simtune.models.gp import MultiSourceDerivativeGP
from simtune.models.hyperposterior import standard_normals
from simtune.models.kernels import DTYPE, SEKernel, as_float64
from simtune.optimizers.base import (
    Observation,
    Optimizer,
    OptimizerConfig,
    Query,
    Routine,
    StateError,
    _array,
    _integer,
    check_direction,
    check_seed,
)

if TYPE_CHECKING:
    from simtune.models.prior import Prior

REAL = 0
UNCOMMITTED = ("step", "stay", "best")
# The published code clamps every entry of Σ' from below before the commitment check.
_REFERENCE_COVARIANCE_FLOOR = 1e-9


@dataclass(frozen=True)
class Candidate:
    """Best design point on one source: GI value (explained trace) and its marginal gain."""

    x: np.ndarray
    information: float
    gain: float


@dataclass
class UpdateRecord:
    """What happened in one policy update (for reports and the trade-off figure)."""

    index: int
    theta: np.ndarray
    queries: dict[str, int] = field(default_factory=dict)
    probability: float | None = None
    committed: bool = False
    step: np.ndarray | None = None
    scale: float = 1.0
    incumbent: bool = False
    #: Why each simulator's queries of this update ended (S-HCI-GIBO): "sim-to-real" (the
    #: SimToReal test sent it to the next source), "cap" (`max_sim_queries_per_step`) or
    #: "committed" (the step committed on its data).
    stops: dict[str, str] = field(default_factory=dict)


@dataclass
class _Gathering:
    """The variables of one update's query loop (kept on the optimizer for snapshots)."""

    committed: bool
    stage: int = 0
    previous: float = 0.0
    counts: Counter[int] = field(default_factory=Counter)
    source: int = REAL


class _ModelParts(TypedDict):
    """The point model's kernel, noise and gaps (keywords of its `rebuild`)."""

    kernel: SEKernel
    noise: torch.Tensor
    gaps: dict[int, SEKernel]


def _record_state(record: UpdateRecord) -> dict[str, Any]:
    return {
        "index": record.index,
        "theta": np.array(record.theta, dtype=np.float64),
        "queries": [[str(k), int(v)] for k, v in record.queries.items()],
        "probability": None if record.probability is None else float(record.probability),
        "committed": bool(record.committed),
        "step": None if record.step is None else np.array(record.step, dtype=np.float64),
        "scale": float(record.scale),
        "incumbent": bool(record.incumbent),
        "stops": [[str(k), str(v)] for k, v in record.stops.items()],
    }


def _record_from_state(state: Mapping[str, Any], dim: int) -> UpdateRecord:
    step = state["step"]
    probability = state["probability"]
    return UpdateRecord(
        _integer(state["index"], "update index"),
        _array(state["theta"], (dim,), "update theta").copy(),
        {str(k): _integer(v, "query count") for k, v in state["queries"]},
        None if probability is None else float(probability),
        bool(state["committed"]),
        None if step is None else _array(step, (dim,), "update step").copy(),
        float(state["scale"]),
        bool(state["incumbent"]),
        {str(k): str(v) for k, v in state.get("stops", [])},
    )


@dataclass(frozen=True, kw_only=True)
class GIBOConfig(OptimizerConfig):
    """The keyword arguments of :class:`GIBO` (see there), validated.

    The values are kept as given (None: the default, which may depend on `x0` or on other
    settings); checks that need `x0` (shapes, the prior design region) are the optimizer's.
    """

    #: The optimizer named in messages.
    optimizer: ClassVar[str] = "GIBO"

    lengthscale: Any = None
    outputscale: float | None = None
    noise: float | None = None
    mean: float | str | None = None
    mean_sd: float | None = None
    bounds: Any = None
    eta: float | Mapping[int, float] = 0.25
    delta: float | None = None
    max_queries_per_step: int | None = None
    window: int | str | None = "auto"
    normalize_step: bool = True
    convention: str = "corrected"
    direction: str = "maximize"
    hyperparameters: str = "fixed"
    hyperpriors: Mapping[str, Any] | None = None
    num_restarts: int = 5
    raw_samples: int = 64
    seed: int = 0
    evaluate_incumbent: bool | None = None
    prior_design: int | None = None
    prior_radius: Any = None
    hyperprior: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        check_direction(self.direction)
        check_seed(self.seed)
        if self.convention not in CONVENTIONS:
            raise ValueError(f"convention must be one of {CONVENTIONS}, got {self.convention!r}")
        self._check_hyperparameters()
        self._check_mean()
        self.resolved_hyperprior()
        if self.delta is not None and not (math.isfinite(self.delta) and self.delta > 0):
            raise ValueError(f"delta must be a positive finite half-width, got {self.delta}")
        if int(self.num_restarts) < 1 or int(self.raw_samples) < 1:
            raise ValueError(
                f"num_restarts and raw_samples must be >= 1, got {self.num_restarts} and "
                f"{self.raw_samples}"
            )
        _eta_schedule(self.eta)
        if self.max_queries_per_step is not None and int(self.max_queries_per_step) < 1:
            raise ValueError(f"max_queries_per_step must be >= 1, got {self.max_queries_per_step}")
        if self.window not in ("auto", None) and int(self.window) < 1:
            raise ValueError(f"window must be a positive integer or None, got {self.window!r}")
        if self.hyperparameters == "simulator" and self.hyperpriors is not None:
            raise ValueError("hyperpriors apply to hyperparameters='map' only")
        if not self.incumbent_evaluated and self.convention == "reference":
            raise ValueError(
                "convention='reference' evaluates theta* at every update (the published code); "
                "evaluate_incumbent=False needs convention='corrected'"
            )

    def _check_hyperparameters(self) -> None:
        """`hyperparameters` and what it needs or excludes (lengthscale, the prior design)."""
        if self.hyperparameters not in ("fixed", "map", "simulator"):
            raise ValueError(
                "hyperparameters must be one of ('fixed', 'map', 'simulator'), "
                f"got {self.hyperparameters!r}"
            )
        from_sim = self.hyperparameters == "simulator"
        if self.mean_from_first and from_sim:
            raise ValueError(
                "mean='first' and hyperparameters='simulator' both set the prior mean; give one"
            )
        if from_sim:
            if self.prior_design is not None and int(self.prior_design) < 2:
                raise ValueError(f"prior_design must be at least 2, got {self.prior_design}")
        elif self.lengthscale is None:
            raise TypeError(
                f"{self.optimizer} needs lengthscale (or hyperparameters='simulator' to "
                "fit it from the simulator)"
            )
        elif self.prior_design is not None or self.prior_radius is not None:
            raise ValueError("prior_design and prior_radius need hyperparameters='simulator'")

    def _check_mean(self) -> None:
        """`mean` (a number, "first" or "gls") and its prior width `mean_sd`."""
        if isinstance(self.mean, str) and self.mean not in ("first", "gls"):
            raise ValueError(f"mean must be a number, 'first' or 'gls', got {self.mean!r}")
        if self.mean_sd is not None and not (
            math.isfinite(float(self.mean_sd)) and float(self.mean_sd) >= 0
        ):
            raise ValueError(
                f"mean_sd must be a finite width >= 0 (mean='gls' for a flat prior), "
                f"got {self.mean_sd!r}"
            )
        if self.mean_sd is not None and isinstance(self.mean, str) and self.mean == "gls":
            raise ValueError("mean='gls' is a flat prior on the mean; it takes no mean_sd")
        if self.mean is not None and not isinstance(self.mean, str):
            if not math.isfinite(float(self.mean)):
                raise ValueError(f"mean must be finite, got {self.mean!r}")

    @property
    def mean_from_first(self) -> bool:
        """Whether the prior mean is the first robot value (mean="first")."""
        return isinstance(self.mean, str) and self.mean == "first"

    @property
    def resolved_mean_sd(self) -> float:
        """`mean_sd` with its default (GIBO: 0, the mean is fixed); inf for mean="gls"."""
        if isinstance(self.mean, str) and self.mean == "gls":
            return math.inf
        return 0.0 if self.mean_sd is None else float(self.mean_sd)

    @property
    def mean_estimated(self) -> bool:
        """Whether the constant mean (and the offsets) is estimated from the data."""
        return self.resolved_mean_sd > 0

    def resolved_hyperprior(self) -> Any:
        """The :class:`~simtune.models.hyperposterior.Hyperprior` of the "marginal" rule."""
        from simtune.models.hyperposterior import Hyperprior

        try:
            return Hyperprior.create(None if self.hyperprior is None else dict(self.hyperprior))
        except TypeError as error:
            raise ValueError(str(error)) from None

    @property
    def incumbent_evaluated(self) -> bool:
        """`evaluate_incumbent` with its default applied (GIBO: True)."""
        return True if self.evaluate_incumbent is None else bool(self.evaluate_incumbent)


@dataclass(frozen=True, kw_only=True)
class HCIGIBOConfig(GIBOConfig):
    """The keyword arguments of :class:`HCIGIBO` (see there): GIBO's and the commitment's."""

    optimizer: ClassVar[str] = "HCIGIBO"

    alpha: float = 0.95
    lipschitz: float | str = "heuristic"
    commitment: str | None = None
    risk: float | None = None
    step_halvings: int | None = None
    uncommitted: str | None = None
    shorter_steps: str | None = None
    max_free_updates: int | None = None

    def __post_init__(self) -> None:
        if self.max_free_updates is not None and int(self.max_free_updates) < 0:
            raise ValueError(f"max_free_updates must be >= 0, got {self.max_free_updates}")
        super().__post_init__()
        self.commitment_rule()
        reference = self.convention == "reference"
        halvings = self.step_halvings
        if halvings is None:
            halvings = self.resolved_step_halvings
        if int(halvings) < 0 or (reference and int(halvings) != 0):
            raise ValueError(
                f"step_halvings must be >= 0 (and 0 with convention='reference'), got {halvings}"
            )
        uncommitted = self.resolved_uncommitted
        if uncommitted not in UNCOMMITTED or (reference and uncommitted != "step"):
            raise ValueError(
                f"uncommitted must be one of {UNCOMMITTED} ('step' with "
                f"convention='reference'), got {uncommitted!r}"
            )
        if self.resolved_shorter_steps not in ("eager", "at-cap"):
            raise ValueError(
                f"shorter_steps must be 'eager' or 'at-cap', got {self.resolved_shorter_steps!r}"
            )

    @property
    def _reference(self) -> bool:
        return self.convention == "reference"

    @property
    def incumbent_evaluated(self) -> bool:
        """Whether an update evaluates θ* on the robot."""
        # Algorithms 1 and 2 evaluate no θ* (docs/deviations.md H10); the published code does.
        if self.evaluate_incumbent is None:
            return self._reference
        return bool(self.evaluate_incumbent)

    @property
    def rule(self) -> str:
        """The commitment rule (default: "heuristic" in the reference convention, else
        "marginal")."""
        if self.commitment is not None:
            return self.commitment
        return "heuristic" if self._reference else "marginal"

    @property
    def resolved_mean_sd(self) -> float:
        """`mean_sd` with its default (the prior width of the level in units of σ_f)."""
        # A mean not stated (0, or the simulator fit's) is a prior centre with width σ_f for
        # the commitment's methods (docs/deviations.md H12); a stated mean is known exactly,
        # and the reference convention keeps the published fixed zero mean.
        if self.mean_sd is None and (self.mean is None or self.mean_from_first):
            return 0.0 if self._reference else 1.0
        return super().resolved_mean_sd

    def commitment_rule(self) -> CommitmentRule:
        """The commitment rule these settings describe."""
        return CommitmentRule(
            self.alpha,
            self.lipschitz,
            cast(Convention, self.convention),  # CommitmentRule refuses any other value
            cast(Rule, self.rule),
            self.risk,
        )

    @property
    def resolved_step_halvings(self) -> int:
        """`step_halvings` with its default (3 in the corrected convention, 0 in the reference)."""
        if self.step_halvings is None:
            return 0 if self._reference else 3
        return int(self.step_halvings)

    @property
    def resolved_uncommitted(self) -> str:
        """`uncommitted` with its default ("step" in the reference convention, else "best")."""
        if self.uncommitted is None:
            return "step" if self._reference else "best"
        return self.uncommitted

    @property
    def resolved_shorter_steps(self) -> str:
        """`shorter_steps` with its default ("eager" in the reference convention, else
        "at-cap")."""
        if self.shorter_steps is None:
            return "eager" if self._reference else "at-cap"
        return self.shorter_steps

    @property
    def resolved_max_free_updates(self) -> int:
        """`max_free_updates` with its default (3)."""
        return 3 if self.max_free_updates is None else int(self.max_free_updates)


class GIBO(Optimizer):
    """Gradient Information with Bayesian Optimization (Müller et al. 2021), ask/tell.

    Args:
        x0: `d` start point.
        bounds: optional `(lower, upper)`; the query box is intersected with it and θ* is kept
            inside it.
        lengthscale: `d` (or scalar) SE lengthscales of f (not needed with
            hyperparameters="simulator").
        outputscale: signal variance σ_f².
        noise: observation noise variance σ_n².
        mean: constant prior mean of f (in the user's direction); "first": the value of the
            first real evaluation (the robot's cost at x0, known after one rollout), for methods
            whose rule depends on the level of the prior mean (e.g. MinUCB's bounds); "gls":
            the generalized-least-squares estimate 1ᵀA⁻¹y / 1ᵀA⁻¹1 on the current data (and
            each simulator's constant offset with it), re-estimated after every evaluation.
            `mean` is the prior centre of the level when `mean_sd` > 0.
        mean_sd: prior standard deviation of the constant mean in units of σ_f (and of each
            simulator's offset in units of its gap's σ_g): the levels are estimated from the
            data under N(mean, (mean_sd·σ_f)²) and their uncertainty enters the commitment;
            0: the mean is known exactly. Default 0 for GIBO and its peers and for a stated
            `mean`; 1 for HCI-GIBO and S-HCI-GIBO in the corrected convention when `mean` is
            not stated or "first" (docs/deviations.md H12).
        eta: step size η, or a schedule {update index: η} (the last key ≤ index applies).
        delta: half-width of the local query box θ* ± δ (default 0.2; with
            hyperparameters="simulator", 0.5 × the mean fitted lengthscale).
        max_queries_per_step: query cap per update (default d; real queries only).
        window: keep the most recent N observations per source (default 5·d; None: keep all).
        normalize_step: step along l ⊙ μ'/‖μ'‖ (True) or along μ' (False).
        convention: "corrected" (default) or "reference" (the published code's quirks).
        direction: "maximize" (default) or "minimize".
        hyperparameters: "fixed", "map" (refit lengthscales/outputscale at each update once
            the window is full) or "simulator": before the first real query, ask the simulator
            (source "sim", role "prior") at a space-filling design of `prior_design` points
            (default 10·d) in the bounds (or x0 ± `prior_radius`), fit lengthscale, outputscale,
            noise and mean by MAP (:mod:`simtune.models.prior`), and after every real
            evaluation ask the simulator at the same θ (role "pair", not added to the model; the
            real − sim pairs are kept for reports); the robot's noise (and S-HCI-GIBO's gap
            variance) then follow the hyperparameter posterior (`hyperprior`). Values given
            explicitly (lengthscale, outputscale, noise, mean, delta) override the fitted ones.
        prior_design: simulator runs of the prior design (hyperparameters="simulator").
        prior_radius: half-width around x0 restricting the prior design region.
        hyperprior: widths of the hyperparameter posterior's prior (a mapping of
            :class:`~simtune.models.hyperposterior.Hyperprior` fields: lengthscale, outputscale,
            noise, gap, samples): how far the stated or fitted kernel scale, signal variance,
            robot noise and gap variance may be off. With hyperparameters="simulator" the point
            model's robot noise (and gap variance) is its posterior mode after every robot
            evaluation; the "marginal" commitment averages over its draws (docs/deviations.md
            H11).
        hyperpriors: MAP hyperpriors (see :mod:`simtune.models.fitting`).
        num_restarts: L-BFGS-B starts for the acquisition.
        raw_samples: Sobol samples scored to pick the starts.
        seed: seed of every random choice.
        evaluate_incumbent: evaluate θ* on the robot at the start of every update (the
            published code; counted against the budget). False is allowed in the corrected
            convention only; None picks the default (GIBO: True; HCI-GIBO and S-HCI-GIBO: True
            in the reference convention, False in the corrected one).

    The keyword arguments form a :class:`GIBOConfig` (each subclass has its own, `Config`),
    validated when it is made.
    """

    method = "gibo"
    Config: ClassVar[type[GIBOConfig]] = GIBOConfig
    _config: GIBOConfig

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        """Set the optimizer up from `config`; subclasses extend it (their state after GIBO's)."""
        self._setup(x0, config)
        c = self._config
        from_sim = c.hyperparameters == "simulator"
        self._mean_from_first = c.mean_from_first
        #: Whether the constant mean (and the gaps' offsets) is re-estimated from the data,
        #: and the prior width of those levels in units of σ_f (σ_g); inf: flat (GLS).
        self._estimate_mean = c.mean_estimated
        self._level_sd = c.resolved_mean_sd
        self._given = {
            name: getattr(c, name)
            for name in ("lengthscale", "outputscale", "noise", "mean", "delta")
            if getattr(c, name) is not None and not (name == "mean" and isinstance(c.mean, str))
        }
        if from_sim:
            self._setup_prior(c.prior_design, c.prior_radius)
        # Placeholders until the simulator fit replaces them (hyperparameters="simulator").
        lengthscale = 1.0 if c.lengthscale is None else c.lengthscale
        outputscale = 1.0 if c.outputscale is None else c.outputscale
        noise = 0.01 if c.noise is None else c.noise
        mean = 0.0 if c.mean is None or isinstance(c.mean, str) else c.mean
        self.convention = c.convention
        self.kernel = SEKernel.create(lengthscale, outputscale, self.dim)
        self.noise = float(noise)
        self.prior_mean = float(mean)
        self.eta_schedule = _eta_schedule(c.eta)
        self.delta = 0.2 if c.delta is None else float(c.delta)
        self.max_queries_per_step = (
            self.dim if c.max_queries_per_step is None else int(c.max_queries_per_step)
        )
        # GIBOConfig: window is "auto", a positive count or None.
        self.window = self._default_window() if c.window == "auto" else cast(int | None, c.window)
        self.normalize_step = bool(c.normalize_step)
        self.hyperparameters = c.hyperparameters
        self.hyperpriors = None if from_sim else hyperpriors_of(c, self.kernel)
        self.num_restarts = int(c.num_restarts)
        self.raw_samples = int(c.raw_samples)
        self.commitment: CommitmentRule | None = None
        #: The hyperparameter posterior of the last "marginal" commitment check (None before).
        self.hyperposterior: Any = None
        self._hyper_cache: tuple[Any, Any] | None = None
        #: The stated hyperparameters (the hyperprior's centre) when the point model moved away
        #: from them (hyperparameters="simulator"); None: the model's own.
        self._centre: _ModelParts | None = None
        self._contradicted: set[str] = set()
        self._hyperprior = c.resolved_hyperprior()
        self._hyperprior_base = self._hyperprior
        #: The real − sim pairs' gap posterior (hyperparameters="simulator"; None before).
        self.pair_estimate: Any = None
        self._normals = standard_normals(self._hyperprior.samples, int(c.seed), self.dim)
        #: Width of each lengthscale's own log factor in the hyperparameter posterior's draws.
        self._ard_sd = np.full(self.dim, float(self._hyperprior.ard))
        self.evaluate_incumbent = c.incumbent_evaluated
        self.step_halvings = 0
        self.uncommitted = "step"
        self.shorter_steps = "eager"
        self._at_cap = False
        self._free_updates = 0
        self._planned: np.ndarray | None = None
        self._tried: tuple[np.ndarray, np.ndarray, list[float]] | None = None
        self._theta = self.x0.copy()
        self._update = 0
        #: Where the routine waits: at the "incumbent" evaluation or at a "query" of the loop.
        self._phase = "incumbent"
        self._gathering: _Gathering | None = None
        self.updates: list[UpdateRecord] = []
        self.model = self._empty_model()

    # ------------------------------------------------------------------ configuration hooks
    def _max_free_updates(self) -> int:
        """Consecutive updates allowed without a real evaluation (then θ* is evaluated)."""
        return 0

    def _default_window(self) -> int | None:
        return 5 * self.dim

    def _empty_model(self) -> MultiSourceDerivativeGP:
        return MultiSourceDerivativeGP(
            torch.zeros(0, self.dim, dtype=DTYPE),
            torch.zeros(0, dtype=DTYPE),
            kernel=self.kernel,
            noise=self.noise,
            mean=self._sign * self.prior_mean,
            n_sources=1,
        )

    def _source_plan(self) -> list[int]:
        """Sources to query in one update, in order (GIBO: only the robot)."""
        return [REAL]

    def _keeps_querying(self, source: int, best: Candidate, previous: float) -> bool:
        """Whether the best candidate on a simulator is still worth evaluating (SimToReal)."""
        return True

    @property
    def source_names(self) -> list[str]:
        """Source names by model index."""
        return ["real"]

    # ------------------------------------------------------------------ state
    @property
    def theta(self) -> np.ndarray:
        """The current policy θ* (a copy)."""
        return self._theta.copy()

    @property
    def lengthscale(self) -> np.ndarray:
        """Current lengthscales of f (they change under MAP refitting)."""
        return self.model.kernel.lengthscale.numpy().copy()

    def eta(self, update: int | None = None) -> float:
        """Step size for a policy update (default: the current one)."""
        index = self._update if update is None else update
        keys = [k for k in self.eta_schedule if k <= index]
        return self.eta_schedule[max(keys)] if keys else self.eta_schedule[min(self.eta_schedule)]

    # ------------------------------------------------------------------ the algorithm
    def _routine(self) -> Routine:
        if self.hyperparameters == "simulator":
            yield from self._fit_prior()
        while True:
            yield from self._update_once()
            self._update += 1

    def _update_once(self) -> Routine:
        record = UpdateRecord(self._update, self.theta)
        self.updates.append(record)
        # Without the incumbent evaluation an update may commit on the data it has and make no
        # real query; after `_max_free_updates` such updates in a row θ* is evaluated, so that
        # every run keeps asking the robot and terminates.
        if self.evaluate_incumbent or self._free_updates >= self._max_free_updates():
            record.incumbent = True
            self._phase = "incumbent"
            yield from self._evaluate(self._theta, REAL, role="incumbent")
        yield from self._after_incumbent(record)

    def _after_incumbent(self, record: UpdateRecord) -> Routine:
        self._refine()
        self._refit()
        # Each update starts below its query cap: before the first query only the full step
        # commits (docs/deviations.md H8; the flag is no longer carried over from the previous
        # update).
        self._at_cap = False
        committed = self.convention == "corrected" and self._commits(record)
        self._gathering = _Gathering(committed=committed)
        yield from self._gather(record, self._gathering)
        self._finish(record)

    def _finish(self, record: UpdateRecord) -> None:
        record.step = self._step(record)
        real = record.incumbent or record.queries.get("real", 0) > 0
        self._free_updates = 0 if real else self._free_updates + 1

    def _gather(self, record: UpdateRecord, state: _Gathering) -> Routine:
        """Query the sources of the plan in order until the commitment holds (or the caps).

        The loop's variables live in `state` (`self._gathering`), so that a snapshot taken at
        one of its queries can continue it (:meth:`_resume`).
        """
        plan = self._source_plan()
        while not state.committed and state.counts[REAL] < self.max_queries_per_step:
            source = plan[state.stage]
            if source != REAL and state.counts[source] >= self._sim_cap():
                record.stops[self.source_names[source]] = "cap"
                state.stage, state.previous = state.stage + 1, 0.0
                continue
            best = self._best_query(source)
            if source != REAL:
                keep = self._keeps_querying(source, best, state.previous)
                state.previous = best.information
                if not keep:
                    # Each simulator gets its own SimToReal test, starting afresh.
                    record.stops[self.source_names[source]] = "sim-to-real"
                    state.stage, state.previous = state.stage + 1, 0.0
                    continue
            state.source = source
            self._phase = "query"
            yield from self._evaluate(best.x, source, role="query")
            self._after_query(record, state)
        record.committed = state.committed
        last = plan[state.stage] if state.stage < len(plan) else REAL
        if state.committed and last != REAL:
            record.stops[self.source_names[last]] = "committed"
        record.queries = {self.source_names[s]: n for s, n in sorted(state.counts.items())}
        self._gathering = None

    def _after_query(self, record: UpdateRecord, state: _Gathering) -> None:
        state.counts[state.source] += 1
        self._at_cap = state.counts[REAL] >= self.max_queries_per_step
        state.committed = self._commits(record)

    def _resume(self, pending: Query) -> Routine:
        record = self.updates[-1]
        observation: Observation = yield pending
        if self._phase == "incumbent":
            self._add(observation, REAL)
            yield from self._after_incumbent(record)
        else:
            state = self._gathering
            assert state is not None
            self._add(observation, state.source)
            self._after_query(record, state)
            yield from self._gather(record, state)
            self._finish(record)
        self._update += 1
        yield from self._routine()

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> dict[str, Any] | None:
        """As :meth:`Optimizer.snapshot`; None with hyperparameters="simulator", whose prior
        design and real/sim pairs are routine phases the snapshot format does not capture yet
        (such a study replays its events, as every study did before snapshots)."""
        if self.hyperparameters == "simulator":
            return None
        return super().snapshot()

    def _state(self) -> dict[str, Any]:
        gathering = self._gathering
        tried = self._tried
        return {
            "theta": self._theta.copy(),
            "update": self._update,
            "free_updates": self._free_updates,
            "at_cap": self._at_cap,
            "planned": None if self._planned is None else np.array(self._planned, dtype=np.float64),
            "tried": None
            if tried is None
            else {
                "steps": np.array(tried[0], dtype=np.float64),
                "probabilities": np.array(tried[1], dtype=np.float64),
                "scales": [float(x) for x in tried[2]],
            },
            "kernel": {
                "lengthscale": self.kernel.lengthscale.numpy().copy(),
                "outputscale": self.kernel.outputscale,
            },
            "model": self.model.to_state(),
            "mean_from_first": self._mean_from_first,
            # The level prior's centre (the model's mean is its estimate when it is estimated).
            "prior_mean": float(self.prior_mean),
            "updates": [_record_state(record) for record in self.updates],
            "phase": self._phase,
            "gathering": None
            if gathering is None
            else {
                "committed": gathering.committed,
                "stage": gathering.stage,
                "previous": float(gathering.previous),
                "counts": [[int(k), int(v)] for k, v in gathering.counts.items()],
                "source": gathering.source,
            },
        }

    def _load_state(self, state: Mapping[str, Any]) -> None:
        d = self.dim
        self._theta = _array(state["theta"], (d,), "theta").copy()
        self._update = _integer(state["update"], "update")
        self._free_updates = _integer(state["free_updates"], "free_updates")
        self._at_cap = bool(state["at_cap"])
        planned = state["planned"]
        self._planned = None if planned is None else _array(planned, (d,), "planned").copy()
        tried = state["tried"]
        if tried is None:
            self._tried = None
        else:
            scales = [float(x) for x in tried["scales"]]
            steps = _array(tried["steps"], (len(scales), d), "tried steps").copy()
            probabilities = _array(tried["probabilities"], (len(scales),), "probabilities")
            self._tried = (steps, probabilities.copy(), scales)
        kernel = state["kernel"]
        self.kernel = SEKernel(
            torch.from_numpy(_array(kernel["lengthscale"], (d,), "lengthscale").copy()),
            kernel["outputscale"],
        )
        self.model = MultiSourceDerivativeGP.from_state(state["model"])
        # Absent in snapshots written before mean="first" existed (then the mean was fixed).
        self._mean_from_first = bool(state.get("mean_from_first", False))
        # Snapshots written before the mean was estimated had the fixed mean in the model.
        self.prior_mean = float(state.get("prior_mean", self._sign * self.model.mean))
        if self.model.dim != d or self.model.n_sources != len(self.source_names):
            raise StateError("the stored model does not fit this optimizer's sources/dimension")
        self.updates = [_record_from_state(item, d) for item in state["updates"]]
        if not self.updates or self.updates[-1].index != self._update:
            raise StateError("the stored update records do not end at the current update")
        if state["phase"] not in ("incumbent", "query"):
            raise StateError(f"unknown routine phase {state['phase']!r}")
        self._phase = state["phase"]
        gathering = state["gathering"]
        if (gathering is None) != (self._phase == "incumbent"):
            raise StateError("the stored query loop does not match the routine phase")
        if gathering is not None:
            counts: Counter[int] = Counter()
            for key, value in gathering["counts"]:
                counts[_integer(key, "source")] = _integer(value, "count")
            source = _integer(gathering["source"], "source")
            if not 0 <= source < len(self.source_names):
                raise StateError(f"source index {source} out of range")
            self._gathering = _Gathering(
                committed=bool(gathering["committed"]),
                stage=_integer(gathering["stage"], "stage"),
                previous=float(gathering["previous"]),
                counts=counts,
                source=source,
            )

    def _sim_cap(self) -> int:
        return 0

    # ------------------------------------------------------------------ prior from the simulator
    def _setup_prior(self, design: int | None, radius: Any) -> None:
        from simtune.models.prior import default_design_size, design_region

        try:
            self._prior_region = design_region(self.x0, self.bounds, radius)
        except ValueError as error:
            raise ValueError(f"hyperparameters='simulator': {error}") from None
        if not np.all(np.isfinite(self._prior_region[0]) & np.isfinite(self._prior_region[1])):
            raise ValueError(
                "hyperparameters='simulator' needs bounds or prior_radius (a bounded design region)"
            )
        self._prior_n = default_design_size(self.dim) if design is None else int(design)
        if self._prior_n < 2:
            raise ValueError(f"prior_design must be at least 2, got {design}")
        if not self.simulator_names:
            self.simulator_names = ("sim",)
        self.prior: Prior | None = None
        self._pairs: list[tuple[np.ndarray, float, float]] = []
        self._refined_pairs = 0

    @property
    def _prior_source(self) -> str:
        return self.simulator_names[0]

    def _fit_prior(self) -> Routine:
        """Ask the simulator at the prior design, then fit and install the hyperparameters."""
        from simtune.models.prior import fit_hyperparameters, space_filling_design

        lower, upper = self._prior_region
        design = space_filling_design(self.x0, lower, upper, self._prior_n, self.seed)
        values = []
        for theta in design:
            query = self._query(theta, self._prior_source, update=0, role="prior")
            observation: Observation = yield query
            values.append(observation.value)
        fitted = fit_hyperparameters(design, values, lower, upper)
        # The fit saw the values in the routine's maximize convention; the stored prior's mean
        # is in the user's direction (as `fit_prior` returns it).
        prior = replace(fitted, mean=self._sign * fitted.mean)
        self.prior = prior
        self._install_prior(prior)
        if "noise" not in self._given:
            self._hyperprior = replace(self._hyperprior, noise=self._hyperprior.fitted_noise)
        self._hyperprior_base = self._hyperprior
        if "lengthscale" not in self._given:
            # How far each fitted lengthscale may be off, by the simulator data's own Fisher
            # information: the hyperparameter posterior's draws spread each one by as much.
            from simtune.models.hyperposterior import ard_uncertainty

            fit_sd = ard_uncertainty(
                design,
                self.kernel.lengthscale.numpy(),
                self.kernel.outputscale,
                prior.sim_noise,
            )
            floor = self._hyperprior.fitted_ard
            self._ard_sd = np.sqrt(self._ard_sd**2 + fit_sd**2 + floor**2)

    def _install_prior(self, prior: Any) -> None:
        """Use the fitted prior wherever the user gave no value (mean in the user's direction)."""
        given = self._given
        lengthscale = given.get("lengthscale", prior.search_lengthscale)
        outputscale = given.get("outputscale", prior.outputscale)
        self.kernel = SEKernel.create(lengthscale, outputscale, self.dim)
        self.noise = float(given.get("noise", prior.robot_noise))
        self._fitted_noise = self.noise
        self._initial_gap = prior.gap_outputscale
        self.prior_mean = float(given.get("mean", prior.mean))
        self.delta = float(given.get("delta", prior.delta))
        self.model = self._empty_model()
        # The hyperparameter posterior stays centred on these values while `_refine` moves the
        # point model's noise and gap.
        self._fitted_delta = self.delta
        self._fitted_model: _ModelParts = {
            "kernel": self.model.kernel,
            "noise": self.model.noise.clone(),
            "gaps": dict(self.model.gaps),
        }
        self._centre = {
            "kernel": self.model.kernel,
            "noise": self.model.noise.clone(),
            "gaps": dict(self.model.gaps),
        }

    def _pair(self, observation: Observation) -> Routine:
        """Ask the simulator at a θ just evaluated on the robot (data for the gap and noise)."""
        query = self._query(observation.theta, self._prior_source, update=self._update, role="pair")
        sim: Observation = yield query
        self._pairs.append((np.array(observation.theta), observation.value, sim.value))

    def _refine(self) -> None:
        """The robot model from the real − sim pairs (hyperparameters="simulator";
        docs/deviations.md F3, H11): the pairs' posterior
        (:func:`~simtune.models.hyperposterior.pair_posterior`: a GP on real − sim with a
        constant offset, the fitted values as its prior) gives the robot noise (its mode of the
        total noise, less the simulator's, at least half the total) and S-HCI-GIBO's gap
        variance (moved only as far as the pairs reject the prior); the hyperparameter
        posterior of the commitment is re-centred on them with the pairs' uncertainty as its
        widths; the lengthscales and signal variance move only as far as the robot's own rows
        reject the fit. It replaces the earlier switches `narrow_on_gap` and
        `robot_noise_floor`: an offset or white noise between robot and simulator moves the
        offset and the noise, never the lengthscales or δ, and the hyperprior bounds how far a
        few pairs can move the noise."""
        if self.hyperparameters != "simulator" or len(self._pairs) == self._refined_pairs:
            return
        from simtune.models.hyperposterior import pair_posterior

        self._refined_pairs = len(self._pairs)
        if len(self._pairs) < 2:
            return
        pairs = self._pairs[-10 * self.dim :]
        gap_kernel = self._gap_kernel()
        lengthscale = (gap_kernel if gap_kernel is not None else self.kernel).lengthscale
        sim_noise = self.prior.sim_noise if self.prior is not None else 0.0
        base = self._hyperprior_base
        posterior = pair_posterior(
            np.stack([p[0] for p in pairs]),
            np.array([p[1] - p[2] for p in pairs]),
            lengthscale.numpy(),
            self._initial_gap,
            self._fitted_noise + sim_noise,
            gap_width=base.gap,
            noise_width=base.noise if "noise" in self._given else base.fitted_noise,
        )
        self.pair_estimate = posterior
        fitted = self._fitted_model
        # The pairs measure the robot's and the simulator's noise together, V = σ_r² + σ_s²,
        # and the robot's is what the simulator fit's own estimate σ̂_s² leaves of the mode of
        # V. That estimate is itself uncertain, and often too high (the noise of a fit absorbs
        # its misfit: on held-out objective 300 it was 1.9x the truth, and V − σ̂_s² left the
        # robot almost noiseless, 2e-4 against 0.01). Where σ̂_s² claims more than half of V
        # the pairs cannot tell which source has the noise, and the robot gets half.
        floor = 1e-6 * fitted["kernel"].outputscale
        total = (self._fitted_noise + sim_noise) * posterior.factor("noise")
        noise = max(total - sim_noise, 0.5 * total, floor)
        if "noise" in self._given:
            noise = float(fitted["noise"][REAL])
        # The gap variance, like the lengthscales and the signal variance below, moves off its
        # prior only as far as the pairs reject it (the factor nearest 1 within their 95 %
        # interval): pairs that cluster within a fraction of a lengthscale barely see it vary.
        gap = self._initial_gap * posterior.supported_factor("outputscale")
        # The hyperparameter posterior of the robot model starts from the fit with the pairs'
        # noise and gap, as wide as the pairs leave those (at least a quarter of a log unit).
        spread = posterior.summary()
        noise_vector = fitted["noise"].clone()
        noise_vector[REAL] = noise
        self._centre = {
            "kernel": fitted["kernel"],
            "noise": noise_vector,
            "gaps": self._refined_gaps(fitted["gaps"], gap, 1.0),
        }
        self._hyperprior = replace(
            self._hyperprior,
            noise=max(0.25, math.log(spread["noise"]["high"] / spread["noise"]["factor"]) / 1.96)
            if "noise" not in self._given
            else self._hyperprior.noise,
            gap=max(
                0.25,
                math.log(spread["outputscale"]["high"] / spread["outputscale"]["factor"]) / 1.96,
            ),
        )
        self._hyper_cache = None
        self._warn_if_contradicted(posterior, {"outputscale": "gap variance", "noise": "noise"})
        # The point model keeps the fit's lengthscales and signal variance unless the robot's
        # data reject them: then it takes the factor nearest 1 that the posterior's 95 %
        # interval admits (a robot that is rougher or varies more than the simulator narrows
        # the steps and δ only as far as its data demand; an offset or noise does not). δ and
        # β follow. Values the user gave stay.
        robot = self._robot_evidence()
        length = 1.0 if "lengthscale" in self._given else robot.supported_factor("lengthscale")
        signal = 1.0 if "outputscale" in self._given else robot.supported_factor("outputscale")
        kernel = SEKernel(
            fitted["kernel"].lengthscale * length, fitted["kernel"].outputscale * signal
        )
        # The noise and the gap: the pairs' values times the factor of the posterior of all
        # rows centred on them (the robot's own rows tell its noise too): its mode for the
        # noise, and for the gap the factor nearest 1 its interval admits, as above.
        hyper = self._hyperposterior()
        noise_vector = noise_vector.clone()
        if "noise" not in self._given:
            noise_vector[REAL] = max(noise * hyper.factor("noise"), 1e-6 * kernel.outputscale)
        gaps = self._refined_gaps(fitted["gaps"], gap * hyper.supported_factor("gap"), length)
        self.kernel = kernel
        self.noise = float(noise_vector[REAL])
        self.model = self.model.rebuild(kernel=kernel, noise=noise_vector, gaps=gaps)
        if self._estimate_mean:
            self.model = self._with_estimated_mean(self.model)
        if "delta" not in self._given:
            self.delta = self._fitted_delta * length
        self._rescaled(length, signal)

    def _robot_evidence(self) -> Any:
        """The hyperparameter posterior of the robot's own rows (the point model's lengthscale
        and signal factors): under the model the robot's values are f plus noise whatever the
        simulators say, so their marginal likelihood is a valid, robot-only piece of evidence.
        S-HCI-GIBO's full posterior would let the simulator's rows, which see the simulator's
        smoothness and not the robot's, outvote the robot about its own roughness; for
        HCI-GIBO (robot rows only) this is the commitment's posterior itself."""
        model = self.model
        rows = (model.train_source == model.target).nonzero().reshape(-1)
        if rows.numel() == model.n:
            return self._hyperposterior()
        from simtune.models.hyperposterior import fit_hyperposterior

        centre: Mapping[str, Any] = self._centre or {}
        robot = MultiSourceDerivativeGP(
            model.train_X[rows],
            model.train_Y[rows],
            model.train_source[rows],
            kernel=centre.get("kernel", model.kernel),
            noise=centre.get("noise", model.noise),
            target=model.target,
            n_sources=model.n_sources,
            mean=model.mean,
        )
        return fit_hyperposterior(
            robot,
            self._hyperprior,
            self._normals,
            sources=() if self._estimate_mean else None,
            level_sd=self._level_sd,
            centre=self._sign * self.prior_mean,
        )

    def _refined_gaps(
        self, gaps: Mapping[int, SEKernel], outputscale: float, length: float
    ) -> dict[int, SEKernel]:
        """The fitted gaps with the refined gap variance and lengthscale factor (GIBO: none)."""
        return dict(gaps)

    def _rescaled(self, length: float, signal: float) -> None:
        """Hook: settings in units of the kernel follow the robot model (S-HCI-GIBO's β)."""

    def _warn_if_contradicted(self, hyper: Any, labels: Mapping[str, str] | None = None) -> None:
        """Warn once per factor when the data put it beyond 2 prior widths of the stated value."""
        import warnings

        from simtune.models.prior import PriorWarning

        summary = hyper.summary()
        for key in hyper.contradicted():
            name = (labels or {}).get(key, key)
            if name in self._contradicted:
                continue
            self._contradicted.add(name)
            entry = summary[key]
            warnings.warn(
                f"the robot data contradict the prior: they put the {name} at "
                f"{entry['factor']:.3g}x the {'stated' if name in self._given else 'fitted'} "
                f"value (95 % interval {entry['low']:.3g}-{entry['high']:.3g}x; the prior's "
                f"width is {entry['prior_sd']:.3g} in log units)",
                PriorWarning,
                stacklevel=3,
            )

    def robot_model(self) -> dict[str, Any] | None:
        """What the data say about the model's hyperparameters (`simtune study status`): per
        factor on the stated or fitted value its posterior mode, 95 % interval and prior width,
        the factors the data contradict (more than 2 prior widths from 1), the model's robot
        noise and level, and with hyperparameters="simulator" the real − sim pairs' estimate.
        None for a method without the marginal commitment or the simulator fit."""
        marginal = self.commitment is not None and self.commitment.rule == "marginal"
        if not marginal and self.hyperparameters != "simulator":
            return None
        hyper = self._hyperposterior()
        out: dict[str, Any] = {
            "factors": hyper.summary(),
            "contradicted": hyper.contradicted(),
            "robot_noise": float(self.model.noise[REAL]),
            "mean": self._sign * float(self.model.mean),
            "offsets": {
                self.source_names[k]: self._sign * v for k, v in self.model.offsets.items()
            },
        }
        pairs = getattr(self, "pair_estimate", None)
        if pairs is not None:
            labels = {"outputscale": "gap", "noise": "noise"}
            out["pairs"] = {
                "count": len(self._pairs),
                "offset": float(pairs.mode_model.mean),
                "factors": {labels[k]: v for k, v in pairs.summary().items() if k in labels},
                "contradicted": [labels[k] for k in pairs.contradicted() if k in labels],
            }
        return out

    def _gap_source(self) -> int | None:
        """The source whose gap variance is a factor of the hyperparameter posterior."""
        return None

    def _hyperposterior(self) -> Any:
        """The hyperparameter posterior of the current data (cached while the data stay)."""
        from simtune.models.hyperposterior import fit_hyperposterior

        data = self.model.train_Y
        cached = self._hyper_cache
        if cached is not None and cached[0] is data:
            return cached[1]
        model = self.model
        if self._centre is not None:  # the point model was refined: centre on the fit
            model = model.rebuild(**self._centre)
            if self._estimate_mean:
                model = self._with_estimated_mean(model)
        hyper = fit_hyperposterior(
            model,
            self._hyperprior,
            self._normals,
            gap_source=self._gap_source(),
            sources=self._offset_sources() if self._estimate_mean else None,
            level_sd=self._level_sd,
            centre=self._sign * self.prior_mean,
            ard_sd=self._ard_sd,
        )
        self._hyper_cache = (data, hyper)
        self.hyperposterior = hyper
        return hyper

    def _gap_kernel(self) -> SEKernel | None:
        return None

    def _evaluate(self, theta: np.ndarray, source: int, *, role: str) -> Routine:
        """Ask for one evaluation and add it to the model."""
        query = self._query(theta, self.source_names[source], update=self._update, role=role)
        observation: Observation = yield query
        self._add(observation, source)
        if source == REAL and self.hyperparameters == "simulator":
            yield from self._pair(observation)

    def _add(self, observation: Observation, source: int) -> None:
        if self._mean_from_first and source == REAL:
            # mean="first": the prior mean is the first robot value (user direction).
            self._mean_from_first = False
            self.prior_mean = self._sign * float(observation.value)
            self.model = self.model.with_mean(float(observation.value))
        self.model = self.model.condition(
            observation.theta.reshape(1, -1), [observation.value], [source]
        )
        if self.window is not None:
            same = (self.model.train_source == source).nonzero().reshape(-1)
            if same.numel() > int(self.window):
                self.model = self.model.remove(int(same[0]))
        if self._estimate_mean:
            self.model = self._with_estimated_mean(self.model)

    def _offset_sources(self) -> list[int]:
        """Sources whose constant offset from f is estimated with the mean (GIBO: none)."""
        return []

    def _with_estimated_mean(self, model: MultiSourceDerivativeGP) -> MultiSourceDerivativeGP:
        """`model` with its constant mean (and offsets) the GLS estimate on its data."""
        if model.n == 0:
            return model
        mean, offsets = model.gls_mean(
            self._offset_sources(), self._level_sd, self._sign * self.prior_mean
        )
        return model.with_mean(mean, offsets)

    def _refit(self) -> None:
        if self.hyperparameters != "map" or self.model.n < (self.window or 2 * self.dim):
            return
        from simtune.models.fitting import fit_map
        from simtune.models.gp import DerivativeGP

        single = DerivativeGP(
            self.model.train_X,
            self.model.train_Y,
            lengthscale=self.model.kernel.lengthscale,
            outputscale=self.model.kernel.outputscale,
            noise=float(self.model.noise[REAL]),
            mean=self.model.mean,
        )
        fitted = fit_map(single, self.hyperpriors)
        self.kernel = fitted.kernel
        self.model = self.model.rebuild(kernel=fitted.kernel)
        if self._estimate_mean:
            self.model = self._with_estimated_mean(self.model)

    def _box(self) -> tuple[torch.Tensor, torch.Tensor]:
        lower = self._theta - self.delta
        upper = self._theta + self.delta
        if self.bounds is not None:
            lower = np.maximum(lower, self.bounds[0])
            upper = np.minimum(upper, self.bounds[1])
        return as_float64(lower), as_float64(upper)

    def _best_query(self, source: int) -> Candidate:
        acquisition, baseline = self._acquisition(source)
        best = self._search(acquisition, *self._box())
        return Candidate(best.x.numpy(), best.value, best.value - baseline)

    def _acquisition(self, source: int) -> tuple[Callable[[torch.Tensor], torch.Tensor], float]:
        """The acquisition of a query on `source` and its value without the query (GI)."""
        information = GradientInformation(self.model, self._theta)
        return (lambda x: information(x, source)), information.explained

    def _search(
        self,
        acquisition: Callable[[torch.Tensor], torch.Tensor],
        lower: torch.Tensor,
        upper: torch.Tensor,
    ) -> Maximum:
        """Multi-start L-BFGS-B maximum of `acquisition` in [lower, upper] (this run's settings)."""
        return maximize(
            acquisition,
            lower,
            upper,
            rng=self.rng,
            num_restarts=self.num_restarts,
            raw_samples=self.raw_samples,
        )

    # ------------------------------------------------------------------ commitment and step
    def _commits(self, record: UpdateRecord) -> bool:
        if self.commitment is None:
            return False
        mean, cov = self.model.gradient_posterior(self._theta)
        if self.convention == "reference":
            kernel = self.model.kernel
            lipschitz = self.commitment.lipschitz_constant(kernel.lengthscale, kernel.outputscale)
            step = self.eta() * mean
            cov = cov.clamp_min(_REFERENCE_COVARIANCE_FLOOR)
            record.probability = self.commitment.probability(mean, cov, step, lipschitz)
            return record.probability > self.commitment.alpha
        # Step control: the full step η and, if it does not commit, η/2, η/4, … along the same
        # direction; the longest one that commits is the step taken (no extra queries).
        scales = [0.5**k for k in range(self.step_halvings + 1)]
        steps = np.stack([self._step_vector(mean.numpy(), self.eta() * s) for s in scales])
        hyper = self._hyperposterior() if self.commitment.rule == "marginal" else None
        probabilities = self.commitment.step_probabilities(
            self.model, self._theta, mean, cov, steps, hyper
        )
        passing = np.flatnonzero(probabilities > self.commitment.alpha)
        if self.shorter_steps == "at-cap" and not self._at_cap:
            passing = passing[passing == 0]  # only the full step commits before the cap
        chosen = int(passing[0]) if passing.size else 0
        record.probability = float(probabilities[chosen])
        record.scale = scales[chosen]
        self._planned = steps[chosen]
        self._tried = (steps, probabilities, scales)
        return bool(passing.size)

    def _step_vector(self, mean: np.ndarray, eta: float | None = None) -> np.ndarray:
        """The ascent step that `_step` would take for gradient mean `mean`.

        With bounds, components that push θ* further out of an active bound are dropped
        before normalizing (a projected gradient), so a step at a bound keeps its full length
        along the free coordinates instead of being clipped to a sliver.
        """
        if self.bounds is not None:
            lower, upper = self.bounds
            blocked = ((self._theta <= lower) & (mean < 0)) | ((self._theta >= upper) & (mean > 0))
            mean = np.where(blocked, 0.0, mean)
        norm = float(np.linalg.norm(mean))
        if norm == 0.0:
            return np.zeros_like(mean)
        direction = mean / norm * self.lengthscale if self.normalize_step else mean
        target = self._theta + (self.eta() if eta is None else eta) * direction
        if self.bounds is not None:
            target = np.clip(target, self.bounds[0], self.bounds[1])
        return target - self._theta

    def _step(self, record: UpdateRecord) -> np.ndarray:
        corrected_hci = self.commitment is not None and self.convention == "corrected"
        if corrected_hci and record.committed and self._planned is not None:
            step = self._planned
        elif corrected_hci and self.uncommitted == "stay":
            step = np.zeros(self.dim)
            record.probability, record.scale = None, 0.0
        elif corrected_hci and self.uncommitted == "best" and self._tried is not None:
            # The tried step most likely to improve f, or none if no step is even likely to.
            steps, probabilities, scales = self._tried
            best = int(np.argmax(probabilities))
            take = probabilities[best] > 0.5
            step = steps[best] if take else np.zeros(self.dim)
            record.probability = float(probabilities[best]) if take else None
            record.scale = scales[best] if take else 0.0
        else:
            mean = self.model.gradient_posterior(self._theta).mean.numpy()
            step = self._step_vector(mean)
        self._planned, self._tried = None, None
        self._theta = self._theta + step
        return step


class HCIGIBO(GIBO):
    """HCI-GIBO: GIBO that stops querying once the step improves f with probability > alpha.

    Takes every `GIBO` argument plus:

    Args:
        alpha: improvement confidence α (default 0.95).
        lipschitz: gradient-Lipschitz constant L of the heuristic rule, or "heuristic"
            (σ_f²/mean(l), as published).
        commitment: how the improvement probability is computed (corrected convention):
            "exact" (default: Φ(m/√v) of the GP posterior of f(θ*+s) − f(θ*)), "lipschitz"
            (Lemma 1 with a curvature bound that holds with prior probability 1 − `risk`) or
            "heuristic" (Lemma 1 with `lipschitz`). The reference convention uses "heuristic".
        risk: prior probability that the curvature bound of the lipschitz rule fails.
        step_halvings: when the full step does not commit, also try η/2, …, η/2^k and take the
            longest that commits (default 3 in the corrected convention, 0 in the reference).
        uncommitted: what to do when the query cap is reached without commitment: "step" (take
            the full step anyway, as published; the reference default), "stay" (keep θ*) or
            "best" (the tried step with the highest improvement probability if that is above
            1/2, else stay; the corrected default).
        shorter_steps: "at-cap" (corrected default: before the query cap only the full step
            commits; at the cap the longest committing shorter step is taken) or "eager"
            (commit as soon as any tried step length commits, the longest one).
        max_free_updates: without `evaluate_incumbent` (the corrected default: θ* is not
            evaluated at every update): updates in a row that may commit without any real
            evaluation before θ* is evaluated (default 3), which bounds the simulator work per
            real evaluation.
    """

    method = "hci-gibo"
    Config = HCIGIBOConfig
    _config: HCIGIBOConfig

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        super()._start(x0, config)
        c = self._config
        self.commitment = c.commitment_rule()
        self.step_halvings = c.resolved_step_halvings
        self.uncommitted = c.resolved_uncommitted
        self.shorter_steps = c.resolved_shorter_steps
        reference = self.convention == "reference"
        fitted = self.hyperparameters == "simulator"
        if c.rule == "heuristic" and (reference or not self.normalize_step) and not fitted:
            constant = self.commitment.lipschitz_constant(
                self.kernel.lengthscale, self.kernel.outputscale
            )
            self.commitment.warn_if_infeasible(constant, max(self.eta_schedule.values()))

    def _max_free_updates(self) -> int:
        return self._config.resolved_max_free_updates


def _eta_schedule(eta: float | Mapping[Any, float]) -> dict[int, float]:
    schedule = {int(k): float(v) for k, v in eta.items()} if isinstance(eta, Mapping) else {0: eta}
    if not schedule or any(not (v > 0 and np.isfinite(v)) for v in schedule.values()):
        raise ValueError(f"eta must be a positive step size or schedule, got {eta!r}")
    return {k: float(v) for k, v in sorted(schedule.items())}
