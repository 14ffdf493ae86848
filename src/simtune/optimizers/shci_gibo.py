"""S-HCI-GIBO (paper Algorithm 2): HCI-GIBO that first exhausts one or more simulators.

Per policy update, after the robot evaluates θ*:
    for each simulator, cheapest first:
        query it while its best candidate still explains enough real-gradient variance
        (SimToReal, eq. simtoreal_switching), at most `max_sim_queries_per_step` times;
    then query the robot (at most `max_queries_per_step` times);
    stop as soon as the HCI commitment holds for the *real* gradient (possibly on simulator
    data alone), and step.

SimToReal test on the best simulator candidate x (gain(x) = Tr Σ'(D) − Tr Σ'(D ∪ {x}), the
reduction of the trace of the robot gradient's covariance Σ' that the query would bring):
    corrected, default:
                gain(x) > β keeps simulating (≤ β switches, as Algorithm 2 writes)
    corrected, `sim_price` given (the price rule, docs/deviations.md S1):
                gain(x) > c · gain(z) keeps simulating, z the best robot candidate at the same
                data and c = `sim_price`, the price of a simulator rollout in robot rollouts:
                the query that buys more gradient information per unit price is taken (greedy
                information per cost). Both gains are traces of the same Σ', so the rule has no
                scale: it does not change with d, the lengthscales or σ_f², which an absolute
                threshold does (at d = 52 the default β = 1 rejects every simulator candidate).
                At d = 52 (sim_price = 0.1, two held-out exact-GP objectives) it gained after
                10 robot evaluations about twice what β = 1 gains after 50; it is not the
                default: one more acquisition search per simulator query and ~600 simulator
                queries cost 57x the optimizer time, and at d = 20 it bought nothing
                (docs/synthetic-results.md, "The SimToReal price rule").
    reference:  GI(x) − GI(previous candidate) ≥ β/d keeps simulating (the published code: the
                signed difference of consecutive cumulative values, with GI(previous) = 0 for the
                first candidate of an update, and of each further simulator)
A rejected simulator candidate is not evaluated.

Model (docs/deviations.md S8): f_sim = f + g with g ~ GP(0, K_m) independent of f
(`gap_on="sim"`), or the paper text's variant f_real = f_sim + g (`gap_on="real"`, one
simulator only).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar, cast

import torch

from simtune.models.gp import MultiSourceDerivativeGP
from simtune.models.kernels import DTYPE, SEKernel
from simtune.models.prior import SIM_NOISE_FLOOR
from simtune.optimizers.base import OptimizerConfig, check_bounds
from simtune.optimizers.gibo import GIBO, HCIGIBO, REAL, Candidate, HCIGIBOConfig

GAP_PLACEMENTS = ("sim", "real")
#: hyperparameters="simulator", reference convention: β = BETA_FRACTION · σ_f² Σ_j 1/l_j² (the
#: prior trace of Σ').
BETA_FRACTION = 1e-3
ACQUISITION_BOXES = ("local", "global")


@dataclass(frozen=True)
class SimulatorPrior:
    """Reality-gap prior and relative cost of one simulator.

    Attributes:
        lengthscale: `d` (or scalar) lengthscales of the gap kernel K_m.
        outputscale: gap variance σ_m².
        noise: simulator noise variance (default: the robot's).
        cost: relative cost; cheaper simulators are exhausted first.
    """

    lengthscale: Any
    outputscale: float
    noise: float | None = None
    cost: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form."""
        lengthscale = self.lengthscale
        if hasattr(lengthscale, "tolist"):
            lengthscale = lengthscale.tolist()
        return {
            "lengthscale": lengthscale,
            "outputscale": float(self.outputscale),
            "noise": None if self.noise is None else float(self.noise),
            "cost": float(self.cost),
        }


@dataclass(frozen=True, kw_only=True)
class SHCIGIBOConfig(HCIGIBOConfig):
    """The keyword arguments of :class:`SHCIGIBO` (see there): HCI-GIBO's and the simulators'.

    `simulators`, when given, is kept as {name: SimulatorPrior} in the given order.
    """

    optimizer: ClassVar[str] = "SHCIGIBO"

    sim_lengthscale: Any = None
    sim_outputscale: float | None = None
    sim_noise: float | None = None
    sim_noise_floor: float = SIM_NOISE_FLOOR
    simulators: Mapping[str, SimulatorPrior | Mapping[str, Any]] | None = None
    beta: float | None = None
    sim_price: float | None = None
    max_sim_queries_per_step: int | None = None
    gap_on: str = "sim"
    acquisition_box: str | tuple[Any, Any] = "local"

    def __post_init__(self) -> None:
        priors = self._stated_priors()
        if self.simulators is not None:
            object.__setattr__(self, "simulators", priors)
        if self.gap_on not in GAP_PLACEMENTS:
            raise ValueError(f"gap_on must be one of {GAP_PLACEMENTS}, got {self.gap_on!r}")
        if self.gap_on == "real" and len(priors) != 1:
            raise ValueError("gap_on='real' is defined for exactly one simulator")
        box = self.acquisition_box
        if isinstance(box, str):
            if box not in ACQUISITION_BOXES:
                raise ValueError(
                    f"acquisition_box must be one of {ACQUISITION_BOXES} or a (lower, upper) "
                    f"box, got {box!r}"
                )
            if box == "global" and self.bounds is None:
                raise ValueError("acquisition_box='global' needs bounds")
        if self.hyperparameters not in ("fixed", "simulator"):
            raise ValueError(
                "S-HCI-GIBO supports hyperparameters='fixed' or 'simulator' only (no MAP refit)"
            )
        if not (math.isfinite(self.sim_noise_floor) and self.sim_noise_floor >= 0):
            raise ValueError(
                f"sim_noise_floor must be a finite fraction >= 0, got {self.sim_noise_floor!r}"
            )
        if self.beta is not None and not self.beta >= 0:
            raise ValueError(f"beta must be non-negative, got {self.beta}")
        if self.sim_price is not None:
            if self.beta is not None:
                raise ValueError(
                    "give beta (an absolute SimToReal threshold) or sim_price (the price rule), "
                    "not both"
                )
            if not (math.isfinite(self.sim_price) and self.sim_price >= 0):
                raise ValueError(
                    f"sim_price must be a finite price >= 0 (in robot rollouts), got "
                    f"{self.sim_price!r}"
                )
        super().__post_init__()
        if self.max_sim_queries_per_step is not None and int(self.max_sim_queries_per_step) < 0:
            raise ValueError(
                f"max_sim_queries_per_step must be >= 0, got {self.max_sim_queries_per_step}"
            )

    def _stated_priors(self) -> dict[str, SimulatorPrior]:
        return _simulator_priors(
            self.sim_lengthscale,
            self.sim_outputscale,
            self.sim_noise,
            self.simulators,
            fitted=self.hyperparameters == "simulator",
        )

    @cached_property
    def priors(self) -> dict[str, SimulatorPrior]:
        """The stated simulator priors, cheapest first (None entries: fitted later)."""
        # Stable sort: equal costs keep the user's order.
        return dict(sorted(self._stated_priors().items(), key=lambda item: item[1].cost))


class SHCIGIBO(HCIGIBO):
    """S-HCI-GIBO: HCI-GIBO with simulators as extra, free information sources.

    Takes every `HCIGIBO` argument plus:

    Args:
        sim_lengthscale: gap lengthscales for a single simulator named "sim".
        sim_outputscale: gap variance σ_m² for that simulator.
        sim_noise: its noise variance (default: `noise`; with hyperparameters="simulator",
            max(fitted simulator noise, sim_noise_floor · σ_f²)).
        sim_noise_floor: with hyperparameters="simulator" and no stated simulator noise, the
            simulator's observations get noise at least this fraction of the fitted σ_f²
            (default 1e-3, the robot's floor; :meth:`simtune.models.prior.Prior.sim_model_noise`).
        simulators: instead of the three above, {name: SimulatorPrior} for one or more
            simulators (cheapest first by `cost`).
        beta: SimToReal threshold β (default 1.0; with hyperparameters="simulator",
            BETA_FRACTION × the prior trace of the real gradient covariance, σ_f² Σ_j 1/l_j²,
            of the fitted prior).
        sim_price: instead of β, the price rule (corrected convention): the price of one
            simulator rollout in robot rollouts; a simulator query is made while its gain
            exceeds sim_price × the gain of the best robot query.
        max_sim_queries_per_step: safety cap on queries per simulator and update (default 10·d).
        gap_on: "sim" (the published model, default) or "real" (the paper's text).
        acquisition_box: "local" (θ* ± δ ∩ bounds, default), "global" (the bounds), or an
            explicit (lower, upper) box that does not clip θ* (the published synthetic
            configuration: queries in [0, 1]^d, θ* unbounded).
    """

    method = "s-hci-gibo"
    Config = SHCIGIBOConfig
    _config: SHCIGIBOConfig

    #: The simulator priors once the simulator fit filled them in (hyperparameters="simulator").
    _fitted_priors: dict[str, SimulatorPrior] | None = None

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        super()._start(x0, config)
        c = self._config
        self.gap_on = c.gap_on
        self._beta_given = c.beta is not None
        self.beta = 1.0 if c.beta is None else float(c.beta)
        #: The SimToReal rule: "beta" (default) or "price" (`sim_price` given, corrected).
        price = c.sim_price is not None and c.convention == "corrected"
        self.sim_to_real = "price" if price else "beta"
        self.sim_price = None if c.sim_price is None else float(c.sim_price)
        #: The best robot candidate the price rule computed at the current data (the robot
        #: stage that follows a switch takes it instead of searching again; never kept past a
        #: query, so snapshots need not hold it).
        self._robot_candidate: tuple[Any, Candidate] | None = None
        self.acquisition_box = c.acquisition_box
        self._max_sim = c.max_sim_queries_per_step
        # An explicit box fixes where queries are made without clipping θ* (the published
        # synthetic setting: a global [0, 1]^d query box and no bounds on θ*).
        box = c.acquisition_box
        self._fixed_box = None if isinstance(box, str) else check_bounds(box, self.dim)

    # ------------------------------------------------------------------ hooks of GIBO
    # They run inside GIBO's setup, so they read the configuration (`_config`), not state
    # that this class sets up after GIBO's.
    def _default_window(self) -> int | None:
        # The published dual model keeps every observation (its window clip is dead code).
        return None if self._config.convention == "reference" else 5 * self.dim

    # A read-only property over the base's writable attribute (no stub at fault: the one
    # assignment, in GIBO's `_setup_prior`, runs only without simulators, never here).
    @property
    def simulator_names(self) -> tuple[str, ...]:  # type: ignore[override]  # read-only, see above
        """The simulators' names, cheapest first."""
        return tuple(self._config.priors)

    @property
    def _priors(self) -> dict[str, SimulatorPrior]:
        fitted = self._fitted_priors
        return dict(self._config.priors if fitted is None else fitted)

    def _empty_model(self) -> MultiSourceDerivativeGP:
        noise = [self.noise]
        gaps: dict[int, SEKernel] = {}
        gap_on = self._config.gap_on
        for index, prior in enumerate(self._priors.values(), start=1):
            noise.append(self.noise if prior.noise is None else float(prior.noise))
            # None (hyperparameters="simulator", before the fit): a placeholder until the fit.
            gap = SEKernel.create(
                1.0 if prior.lengthscale is None else prior.lengthscale,
                1.0 if prior.outputscale is None else prior.outputscale,
                self.dim,
            )
            gaps[REAL if gap_on == "real" else index] = gap
        return MultiSourceDerivativeGP(
            torch.zeros(0, self.dim, dtype=DTYPE),
            torch.zeros(0, dtype=DTYPE),
            kernel=self.kernel,
            noise=noise,
            gaps=gaps,
            mean=self._sign * self.prior_mean,
            n_sources=1 + len(self._priors),
        )

    @property
    def source_names(self) -> list[str]:
        """The sources' names: the robot, then the simulators."""
        return ["real", *self.simulator_names]

    def _source_plan(self) -> list[int]:
        return [*range(1, 1 + len(self._priors)), REAL]

    def _install_prior(self, prior: Any) -> None:
        # Gap priors not given: the fitted lengthscales and GAP_FRACTION · σ_f²; simulator
        # noise not given: the fitted simulator noise.
        fitted = {}
        for name, stated in self._priors.items():
            fitted[name] = SimulatorPrior(
                prior.search_lengthscale if stated.lengthscale is None else stated.lengthscale,
                prior.gap_outputscale if stated.outputscale is None else stated.outputscale,
                prior.sim_model_noise(self._config.sim_noise_floor)
                if stated.noise is None
                else stated.noise,
                stated.cost,
            )
        self._fitted_priors = fitted
        super()._install_prior(prior)
        if not self._beta_given:
            self.beta = (
                BETA_FRACTION
                * self.kernel.outputscale
                * float(torch.sum(self.kernel.lengthscale**-2))
            )
        self._fitted_beta = self.beta
        first = self._priors[self._prior_source]
        self._initial_gap = float(first.outputscale)

    def _gap_index(self) -> int:
        return REAL if self.gap_on == "real" else 1 + self.simulator_names.index(self._prior_source)

    def _gap_kernel(self) -> SEKernel | None:
        return self.model.gaps.get(self._gap_index())

    def _gap_source(self) -> int | None:
        return self._gap_index()

    def _refined_gaps(
        self, gaps: Mapping[int, SEKernel], outputscale: float, length: float
    ) -> dict[int, SEKernel]:
        out = dict(gaps)
        index = self._gap_index()
        stated = self._config.priors[self._prior_source].lengthscale is not None
        scale = 1.0 if stated else length
        out[index] = SEKernel(out[index].lengthscale * scale, outputscale)
        return out

    def _rescaled(self, length: float, signal: float) -> None:
        if not self._beta_given:  # β is in units of σ_f² Σ l⁻², the prior trace of Σ'
            self.beta = self._fitted_beta * signal / length**2

    def _offset_sources(self) -> list[int]:
        # Each simulator's gap has a constant mean (its offset from f), estimated with f's.
        return list(range(1, 1 + len(self._priors)))

    def _sim_cap(self) -> int:
        return 10 * self.dim if self._max_sim is None else int(self._max_sim)

    def _keeps_querying(self, source: int, best: Candidate, previous: float) -> bool:
        if self.convention == "reference":
            return best.information - previous >= self.beta / self.dim
        if self.sim_to_real == "beta":
            return best.gain > self.beta
        assert self.sim_price is not None
        robot = GIBO._best_query(self, REAL)
        self._robot_candidate = (self.model.train_Y, robot)
        return best.gain > self.sim_price * robot.gain

    def _best_query(self, source: int) -> Candidate:
        cached, self._robot_candidate = self._robot_candidate, None
        if source == REAL and cached is not None and cached[0] is self.model.train_Y:
            return cached[1]
        return super()._best_query(source)

    def _box(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self._fixed_box is not None:
            return torch.as_tensor(self._fixed_box[0]), torch.as_tensor(self._fixed_box[1])
        if self.acquisition_box == "global":
            assert self.bounds is not None
            return torch.as_tensor(self.bounds[0]), torch.as_tensor(self.bounds[1])
        return super()._box()

    @property
    def simulators(self) -> dict[str, SimulatorPrior]:
        """Simulator priors, cheapest first."""
        return dict(self._priors)


def _simulator_priors(
    lengthscale: Any,
    outputscale: float | None,
    noise: float | None,
    simulators: Mapping[str, SimulatorPrior | Mapping[str, Any]] | None,
    *,
    fitted: bool = False,
) -> dict[str, SimulatorPrior]:
    single = lengthscale is not None or outputscale is not None
    if simulators is not None:
        if single:
            raise ValueError("give either sim_lengthscale/sim_outputscale or simulators, not both")
        priors = {
            str(name): prior if isinstance(prior, SimulatorPrior) else SimulatorPrior(**prior)
            for name, prior in simulators.items()
        }
        if not priors:
            raise ValueError("simulators must name at least one simulator")
    elif fitted:
        # Filled in from the simulator fit (None: not given; `_install_prior` replaces it).
        priors = {"sim": SimulatorPrior(lengthscale, cast(float, outputscale), noise)}
    else:
        if lengthscale is None or outputscale is None:
            raise ValueError("S-HCI-GIBO needs sim_lengthscale and sim_outputscale (or simulators)")
        priors = {"sim": SimulatorPrior(lengthscale, outputscale, noise)}
    if "real" in priors:
        raise ValueError("'real' is reserved for the robot; rename that simulator")
    for name, prior in priors.items():
        if not prior.cost >= 0:
            raise ValueError(f"simulator {name!r} has a negative cost {prior.cost}")
    return priors
