"""TuRBO-1 (Eriksson et al. 2019), after BoTorch's trust-region tutorial, with batch size 1.

State: side length L (initially L_init = 0.8 in unit-cube coordinates), success and failure
counters, the best value y* of the current run.

One step:
    centre c = the evaluated point of the current run with the highest posterior mean
               (`centre="posterior-mean"`, default), or its best observed point ("best-observed")
    w = l̃ / mean(l̃), w ← w / (Π_j w_j)^{1/d}      (l̃ = lengthscales in unit-cube units)
    TR = [c − w L/2, c + w L/2] ∩ bounds             (per coordinate, times the bounds' width)
    query x = argmax of a Thompson sample over candidates in TR (default), or of log EI in TR
    y > y* + 10⁻³|y*|  → success, else failure
    τ_succ successes in a row → L ← min(2L, L_max);  τ_fail failures in a row → L ← L/2
    L < L_min = 0.5⁷ → restart: forget the data, L ← L_init, evaluate a fresh Sobol design

Thompson candidates (the tutorial's recipe): n_cand = min(5000, max(2000, 200·d)) Sobol points in
the TR, of which each coordinate replaces the centre's with probability min(1, 20/d) (at least one
coordinate per candidate); one posterior sample over the candidates picks the query: a pathwise
one (`sampler="pathwise"`, the default: M = 2048 random Fourier features of the prior plus
Matheron's update, `simtune.models.pathwise`; O(n_cand·(M·d + n)) per step), or the exact joint
sample (`sampler="exact"`, the tutorial's: an n_cand x n_cand covariance and its Cholesky factor
per step, about 2 CPU-s at n_cand = 5000). Over paths the pathwise sample has the exact posterior
mean and covariance; one path's covariance differs from it by O(1/√M) (23 % in Frobenius norm
at d = 52, M = 2048), which did not change the argmax distribution measurably on real TuRBO
states. On 5 within-model objectives (seed 0) the pathwise default came within 0.03 of the exact
sample's solution accuracy at d = 32 and 52 in 1/20 and 1/8 of the time; seed 1 fell 0.07
short at d = 32 (docs/deviations.md, T1).
τ_fail = ⌈max(4, d)⌉ and τ_succ = 10 (the tutorial; the paper uses 3). The first run starts from
x0 (plus `n_init − 1` Sobol points; `n_init` is an integer, default 1, or "2d" for 2·d, the
paper's choice); the hyperparameters are the known ones unless "map".

Under noise the best observation is an optimistic pick (the largest of many noisy values), so by
default both the trust-region centre and the recommendation `theta` are the evaluated point with
the highest posterior mean (docs/deviations.md, T2): the centre over the current run's points
under the run's GP, the recommendation over every run's points under a GP on all evaluations
(same kernel and noise). `centre="best-observed"` restores the tutorial's rule for both (the best
noisy observation), which is also what a configuration stored before the argument existed
replays with (with `sampler="exact"` if it has no sampler either). The success test
(y > y* + 10⁻³|y*|) compares observations, as in the tutorial, under either rule.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from simtune.models.gp import DerivativeGP
from simtune.models.kernels import DTYPE, SEKernel
from simtune.models.linalg import robust_cholesky
from simtune.models.pathwise import DEFAULT_FEATURES, pathwise_sample
from simtune.optimizers.base import (
    Observation,
    OptimizerConfig,
    Query,
    Routine,
    StateError,
    _array,
    _integer,
)
from simtune.optimizers.gp_baseline import BoundedGPBaselineConfig, GPBaseline

logger = logging.getLogger(__name__)

ACQUISITIONS = ("ts", "ei")
SAMPLERS = ("exact", "pathwise")
CENTRES = ("posterior-mean", "best-observed")
# Relative jitter on the candidates' posterior covariance before the joint sample.
_SAMPLE_JITTER = 1e-8


@dataclass
class TrustRegionState:
    """Trust-region side length and counters of TuRBO-1 (unit-cube units)."""

    length: float
    success_counter: int = 0
    failure_counter: int = 0
    best_value: float = -math.inf
    restarts: int = 0


@dataclass(frozen=True, kw_only=True)
class TuRBOConfig(BoundedGPBaselineConfig):
    """The keyword arguments of :class:`TuRBO` (see there), validated."""

    optimizer: ClassVar[str] = "TuRBO"
    acquisition: str = "ts"
    length_init: float = 0.8
    length_min: float = 0.5**7
    length_max: float = 1.6
    success_tolerance: int = 10
    failure_tolerance: int | None = None
    n_init: int | str = 1
    n_candidates: int | None = None
    sampler: str = "pathwise"
    n_features: int = DEFAULT_FEATURES
    centre: str = "posterior-mean"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.acquisition not in ACQUISITIONS:
            raise ValueError(f"acquisition must be one of {ACQUISITIONS}, got {self.acquisition!r}")
        if not 0 < self.length_min <= self.length_init <= self.length_max:
            raise ValueError(
                "need 0 < length_min <= length_init <= length_max, got "
                f"{self.length_min}, {self.length_init}, {self.length_max}"
            )
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if self.centre not in CENTRES:
            raise ValueError(f"centre must be one of {CENTRES}, got {self.centre!r}")
        check_n_init(self.n_init)


def check_n_init(n_init: Any) -> None:
    """Refuse an `n_init` that is neither a positive integer nor "2d"."""
    if n_init == "2d":
        return
    if isinstance(n_init, bool) or not isinstance(n_init, int | np.integer) or n_init < 1:
        raise ValueError(f'n_init must be a positive integer or "2d", got {n_init!r}')


class TuRBO(GPBaseline):
    """TuRBO-1: one trust region, Thompson sampling (or log EI) inside it, ask/tell.

    The recommendation `theta` is the evaluated point (of any run) with the highest posterior
    mean under a GP on every evaluation, or the best observed one (`centre="best-observed"`).

    The keywords `x0`, `lengthscale`, `outputscale`, `noise`, `mean`, `hyperparameters`,
    `hyperpriors`, `direction` are those of every GP baseline (:class:`GPBaseline`). Its own
    keywords, and the shared ones that mean more here:

    Args:
        bounds: `(lower, upper)` search box (required).
        acquisition: "ts" (Thompson sampling on candidates, default) or "ei" (log EI in the TR).
        length_init: L_init.
        length_min: L_min (restart below it).
        length_max: L_max.
        success_tolerance: τ_succ.
        failure_tolerance: τ_fail (default ⌈max(4, d)⌉).
        n_init: size of each run's initial design (the first run's first point is x0): an
            integer >= 1 or "2d" (2·d).
        n_candidates: Thompson candidates (default min(5000, max(2000, 200·d))).
        sampler: Thompson sample over the candidates: "pathwise" (default) or "exact" (joint).
        n_features: Fourier features of a pathwise sample.
        centre: trust-region centre and recommendation: "posterior-mean" (the evaluated point
            with the highest posterior mean, default) or "best-observed" (the best observation).
        num_restarts: L-BFGS-B starts for "ei".
        raw_samples: Sobol raw samples for "ei".
        seed: seed of every random choice.
    """

    method = "turbo"
    Config = TuRBOConfig
    _config: TuRBOConfig
    #: Never None: TuRBO needs bounds (`BoundedGPBaselineConfig`).
    bounds: tuple[np.ndarray, np.ndarray]

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        super()._start(x0, config)
        c = self._config
        acquisition, sampler, n_features, centre = c.acquisition, c.sampler, c.n_features, c.centre
        length_init, length_min, length_max = c.length_init, c.length_min, c.length_max
        success_tolerance, failure_tolerance = c.success_tolerance, c.failure_tolerance
        n_init, n_candidates = c.n_init, c.n_candidates
        self.acquisition = acquisition
        self.sampler = sampler
        self.n_features = int(n_features)
        self.length_init = float(length_init)
        self.length_min = float(length_min)
        self.length_max = float(length_max)
        self.success_tolerance = int(success_tolerance)
        self.failure_tolerance = (
            math.ceil(max(4.0, float(self.dim)))
            if failure_tolerance is None
            else int(failure_tolerance)
        )
        self.centre = centre
        self.n_init = 2 * self.dim if n_init == "2d" else int(n_init)
        self.n_candidates = (
            min(5000, max(2000, 200 * self.dim)) if n_candidates is None else int(n_candidates)
        )
        for name in (
            "success_tolerance",
            "failure_tolerance",
            "n_candidates",
            "n_features",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        self.state = TrustRegionState(self.length_init)
        self._best: tuple[float, np.ndarray] = (-math.inf, self.x0.copy())
        self._width = self.bounds[1] - self.bounds[0]
        self._design: list[np.ndarray] = []
        self._phase = "initial"
        # The recommendation of centre="posterior-mean", cached per (data count, kernel).
        self._recommended: tuple[tuple[int, SEKernel], np.ndarray] | None = None

    @property
    def theta(self) -> np.ndarray:
        """The recommendation: the evaluated point (of any run) with the highest posterior mean
        under a GP on every evaluation (centre="posterior-mean"), or the best observed one."""
        if self.centre == "best-observed" or not self.history:
            return self._best[1].copy()
        key = (len(self.history), self.kernel)
        if self._recommended is None or self._recommended[0] != key:
            x = torch.as_tensor(np.array([q.theta for q, _ in self.history]), dtype=DTYPE)
            y = torch.as_tensor([self._sign * v for _, v in self.history], dtype=DTYPE)
            everything = DerivativeGP(
                x,
                y,
                lengthscale=self.kernel.lengthscale,
                outputscale=self.kernel.outputscale,
                noise=self.noise,
                mean=self._sign * self.prior_mean,
                dim=self.dim,
            )
            self._recommended = (key, _argmax_mean(everything))
        return self._recommended[1].copy()

    # ------------------------------------------------------------------ the algorithm
    def _routine(self) -> Routine:
        self._design = [self.x0, *self._sobol(self.n_init - 1)]
        while True:
            yield from self._run()

    def _run(self) -> Routine:
        """One TuRBO run: the rest of its initial design, then the trust-region search.

        The remaining design (`_design`) and the trust region live on the optimizer, so a
        snapshot taken at any query can continue the run (:meth:`_resume`).
        """
        while self._design:
            self._phase = "initial"
            yield from self._evaluate(self._design[0], role="initial")
            del self._design[0]
        self.state.best_value = float(self.model.train_Y.max())
        yield from self._search()

    def _search(self) -> Routine:
        while self.state.length >= self.length_min:
            self._refit()
            self._phase = "query"
            yield from self._evaluate(self._next_point(), role="query")
            self._update_state(float(self.model.train_Y[-1]))
        logger.info("TuRBO restart %d (L = %.3g)", self.state.restarts + 1, self.state.length)
        self.state = TrustRegionState(self.length_init, restarts=self.state.restarts + 1)
        self.model = self._empty_model()
        self._design = self._sobol(self.n_init)

    def _resume(self, pending: Query) -> Routine:
        observation: Observation = yield pending
        self._observe(observation)
        self._update += 1
        if self._phase == "initial":
            del self._design[0]
            yield from self._run()
        else:
            self._update_state(float(self.model.train_Y[-1]))
            yield from self._search()
        while True:
            yield from self._run()

    def _state(self) -> dict[str, Any]:
        own = super()._state()
        state = self.state
        own.update(
            {
                "trust_region": {
                    "length": float(state.length),
                    "success_counter": int(state.success_counter),
                    "failure_counter": int(state.failure_counter),
                    "best_value": float(state.best_value),
                    "restarts": int(state.restarts),
                },
                "best_value": float(self._best[0]),
                "best_theta": np.array(self._best[1], dtype=np.float64),
                "design": np.array(self._design, dtype=np.float64).reshape(-1, self.dim),
                "phase": self._phase,
            }
        )
        return own

    def _load_state(self, state: Mapping[str, Any]) -> None:
        super()._load_state(state)
        region = state["trust_region"]
        self.state = TrustRegionState(
            float(region["length"]),
            _integer(region["success_counter"], "success_counter"),
            _integer(region["failure_counter"], "failure_counter"),
            float(region["best_value"]),
            _integer(region["restarts"], "restarts"),
        )
        self._best = (
            float(state["best_value"]),
            _array(state["best_theta"], (self.dim,), "best theta").copy(),
        )
        design = _array(state["design"], None, "design")
        if design.ndim != 2 or design.shape[1] != self.dim:
            raise StateError(f"design has shape {design.shape}, expected (k, {self.dim})")
        self._design = [row.copy() for row in design]
        if state["phase"] not in ("initial", "query") or (
            state["phase"] == "initial" and not self._design
        ):
            raise StateError(f"routine phase {state['phase']!r} does not fit the design")
        self._phase = state["phase"]

    def _observe(self, observation: Observation) -> None:
        super()._observe(observation)
        if observation.value > self._best[0]:
            self._best = (observation.value, np.array(observation.theta, dtype=np.float64))

    def _update_state(self, value: float) -> None:
        """Success/failure bookkeeping and the resizing of the trust region."""
        state = self.state
        if value > state.best_value + 1e-3 * abs(state.best_value):
            state.success_counter += 1
            state.failure_counter = 0
        else:
            state.success_counter = 0
            state.failure_counter += 1
        if state.success_counter == self.success_tolerance:
            state.length = min(2.0 * state.length, self.length_max)
            state.success_counter = 0
        elif state.failure_counter == self.failure_tolerance:
            state.length /= 2.0
            state.failure_counter = 0
        state.best_value = max(state.best_value, value)

    def _centre(self) -> np.ndarray:
        """The evaluated point of the current run with the highest posterior mean
        (centre="posterior-mean") or the best observed one ("best-observed"), clipped into the
        bounds (a point told as run may lie outside them)."""
        if self.centre == "posterior-mean":
            best = _argmax_mean(self.model)
        else:
            best = self.model.train_X[int(torch.argmax(self.model.train_Y))].numpy()
        return np.clip(best, self.bounds[0], self.bounds[1])

    def trust_region(self) -> tuple[np.ndarray, np.ndarray]:
        """Current trust region `(lower, upper)` in user coordinates, inside the bounds."""
        centre = self._centre()
        weights = self.kernel.lengthscale.numpy() / self._width
        weights = weights / weights.mean()
        weights = weights / np.prod(weights ** (1.0 / self.dim))
        half = weights * self.state.length / 2.0 * self._width
        lower = np.maximum(centre - half, self.bounds[0])
        upper = np.minimum(centre + half, self.bounds[1])
        return lower, upper

    def _next_point(self) -> np.ndarray:
        lower, upper = self.trust_region()
        if self.acquisition == "ei":
            return self._log_ei_point(lower, upper)
        return self._thompson_point(lower, upper)

    def _thompson_point(self, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """Maximizer of one posterior sample (pathwise or joint) over candidates in the TR."""
        centre = self._centre()
        perturbed = lower + (upper - lower) * self._unit_sobol(self.n_candidates)
        mask = self.rng.random((self.n_candidates, self.dim)) <= min(1.0, 20.0 / self.dim)
        empty = np.flatnonzero(~mask.any(axis=1))
        mask[empty, self.rng.integers(self.dim, size=empty.size)] = True
        candidates = torch.as_tensor(np.where(mask, perturbed, centre), dtype=DTYPE)
        if self.sampler == "pathwise":
            path = pathwise_sample(self.model, self._torch_generator(), self.n_features)
            return candidates[int(torch.argmax(path(candidates)))].numpy().copy()
        mean, covariance = self._joint_posterior(candidates)
        covariance.diagonal().add_(_SAMPLE_JITTER * self.kernel.outputscale)
        factor = robust_cholesky(covariance)
        normal = torch.randn(len(mean), dtype=DTYPE, generator=self._torch_generator())
        sample = mean + factor @ normal
        return candidates[int(torch.argmax(sample))].numpy().copy()

    def _joint_posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean (`m`) and covariance (`m x m`) of f at the rows of `x`.

        Computed in place: at m = 5000 every `m x m` temporary is 200 MB. Only the lower
        triangle is read by the Cholesky factorization, so no symmetrization is needed.
        """
        model = self.model
        cross = model.kernel(model.train_X, x)
        whitened = torch.linalg.solve_triangular(model.cholesky_factor, cross, upper=False)
        covariance = model.kernel(x, x)
        covariance.addmm_(whitened.T, whitened, alpha=-1.0)
        return model.posterior(x).mean, covariance

    def _unit_sobol(self, count: int) -> np.ndarray:
        engine = torch.quasirandom.SobolEngine(
            self.dim, scramble=True, seed=int(self.rng.integers(2**31 - 1))
        )
        return engine.draw(count, dtype=DTYPE).numpy()

    def _sobol(self, count: int) -> list[np.ndarray]:
        """`count` scrambled Sobol points in the bounds (a run's initial design)."""
        if count <= 0:
            return []
        return list(self.bounds[0] + self._width * self._unit_sobol(count))


def _argmax_mean(model: DerivativeGP) -> np.ndarray:
    """The training point of `model` (n >= 1) with the highest posterior mean (first of ties)."""
    mean = model.posterior(model.train_X).mean
    return model.train_X[int(torch.argmax(mean))].numpy().copy()
