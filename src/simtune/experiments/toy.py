"""The paper's toy examples (Section "Toy examples for intuition and visualization") as data.

Notation:
    f(θ) = sin 2πθ (the robot),  f_sim(θ) = f(θ) + 0.4 cos 2πθ (the simulator),  θ ∈ [0, 1]
    y = f_s(θ) + ε,  ε ~ N(0, 0.01);  θ0 = 0.6;  the maximum of f is at θ = 0.25
    model: f ~ GP(0, K_f), f_sim = f + g with g ~ GP(0, K_m) (`MultiSourceDerivativeGP`,
    gap on the simulator), both SE kernels; source 0 = real, 1 = sim
    Lemma 1 / Theorem 2 with L·η = 1: the step η·μ improves f iff ⟨μ/‖μ‖, ∇f⟩ > (Lη/2)‖μ‖

Three computations, one per figure; each returns plain data (numpy arrays, dataclasses), which
`simtune.plots.toy` draws and the tests check:
    `confidence_cases`        Fig. "Visualization of improvement confidence regions"
    `multi_fidelity_queries`  Fig. "Multi-fidelity queries"
    `shci_gibo_run`           Fig. "Visualization of the S-HCI-GIBO optimization process"

The paper gives no kernel hyperparameters for the toys; `ToySettings` holds the ones chosen here
(see docs/toy.md for the reasons).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from simtune.acquisition.gradient_information import GradientInformation
from simtune.hci import CONVENTIONS, improvement_probability
from simtune.models.gp import MultiSourceDerivativeGP
from simtune.models.kernels import SEKernel
from simtune.optimizers.shci_gibo import SHCIGIBO

REAL, SIM = 0, 1
SOURCE_INDEX = {"real": REAL, "sim": SIM}
OPTIMUM = 0.25
TEST_QUERIES = (0.5, 0.7)


# ---------------------------------------------------------------------------- the toy problem
def objective(theta: np.ndarray | float) -> np.ndarray:
    """Robot objective f(θ) = sin 2πθ."""
    return np.sin(2.0 * np.pi * np.asarray(theta, dtype=np.float64))


def simulator(theta: np.ndarray | float) -> np.ndarray:
    """Biased simulator f_sim(θ) = sin 2πθ + 0.4 cos 2πθ."""
    theta = np.asarray(theta, dtype=np.float64)
    return objective(theta) + 0.4 * np.cos(2.0 * np.pi * theta)


def objective_gradient(theta: np.ndarray | float) -> np.ndarray:
    """f'(θ) = 2π cos 2πθ."""
    return 2.0 * np.pi * np.cos(2.0 * np.pi * np.asarray(theta, dtype=np.float64))


def simulator_gradient(theta: np.ndarray | float) -> np.ndarray:
    """f_sim'(θ) = 2π cos 2πθ − 0.8π sin 2πθ."""
    theta = np.asarray(theta, dtype=np.float64)
    return objective_gradient(theta) - 0.8 * np.pi * np.sin(2.0 * np.pi * theta)


@dataclass(frozen=True)
class ToySettings:
    """Hyperparameters of the 1-D toys (the paper states none of them).

    Attributes:
        lengthscale: K_f lengthscale (≈ 1/2π, the length scale of sin 2πθ).
        outputscale: K_f variance σ_f² (0.5 = variance of sin 2πθ over a period).
        gap_lengthscale: K_m lengthscale (0.4 cos 2πθ has the same frequency as f).
        gap_outputscale: K_m variance σ_m² (0.08 = variance of 0.4 cos 2πθ over a period).
        noise: observation noise variance of both sources (the paper's 0.01).
        theta0: initial policy θ0.
        eta: step size η; the normalized step is η·l = 0.07, so five updates reach 0.25.
        delta: half-width of the local query box θ* ± δ.
        beta: SimToReal threshold β (explained gradient variance of the next sim query).
        alpha: improvement confidence α.
        lipschitz: gradient-Lipschitz constant L = max|f''| = 4π² of the toy objective.
        max_queries_per_step: cap on robot queries per update.
        n_updates: policy updates of the S-HCI-GIBO run.
        seed: seed of the observation noise and of the optimizer.
        grid_size: number of points of the plotting grid on [0, 1].
    """

    lengthscale: float = 0.2
    outputscale: float = 0.5
    gap_lengthscale: float = 0.2
    gap_outputscale: float = 0.08
    noise: float = 0.01
    theta0: float = 0.6
    eta: float = 0.35
    delta: float = 0.2
    beta: float = 1.0
    alpha: float = 0.95
    lipschitz: float = 4.0 * math.pi**2
    max_queries_per_step: int = 3
    n_updates: int = 5
    seed: int = 4
    grid_size: int = 201

    @property
    def grid(self) -> np.ndarray:
        """Plotting grid on [0, 1], `grid_size`."""
        return np.linspace(0.0, 1.0, self.grid_size)

    def model(
        self, theta: np.ndarray, value: np.ndarray, source: np.ndarray
    ) -> MultiSourceDerivativeGP:
        """Dual-source derivative GP on the given data (`n` each), gap on the simulator."""
        return MultiSourceDerivativeGP(
            np.asarray(theta, dtype=np.float64).reshape(-1, 1),
            np.asarray(value, dtype=np.float64),
            np.asarray(source, dtype=np.int64),
            kernel=SEKernel.create(self.lengthscale, self.outputscale, 1),
            noise=[self.noise, self.noise],
            gaps={SIM: SEKernel.create(self.gap_lengthscale, self.gap_outputscale, 1)},
        )


def _observe(
    theta: np.ndarray, source: np.ndarray, noise: float, rng: np.random.Generator
) -> np.ndarray:
    """Noisy observations y = f_s(θ) + ε of each (θ, s) pair (`n`)."""
    exact = np.where(source == SIM, simulator(theta), objective(theta))
    return exact + math.sqrt(noise) * rng.standard_normal(theta.shape[0])


# ---------------------------------------------------------------------------- posterior curves
@dataclass(frozen=True)
class Data:
    """Observations a model is conditioned on (`n` each; source 0 = real, 1 = sim)."""

    theta: np.ndarray
    value: np.ndarray
    source: np.ndarray

    @classmethod
    def of(cls, model: MultiSourceDerivativeGP) -> Data:
        """The training data of `model` (1-D inputs)."""
        return cls(
            model.train_X.numpy()[:, 0].copy(),
            model.train_Y.numpy().copy(),
            model.train_source.numpy().copy(),
        )


@dataclass(frozen=True)
class PosteriorCurves:
    """Posterior of f = f_real and of ∇f over a grid (`m` each).

    Attributes:
        theta: grid.
        mean, std: posterior mean and standard deviation of f(θ).
        gradient_mean, gradient_std: posterior mean and standard deviation of f'(θ), each θ
            conditioned on the same data.
    """

    theta: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    gradient_mean: np.ndarray
    gradient_std: np.ndarray


def posterior_curves(model: MultiSourceDerivativeGP, grid: np.ndarray) -> PosteriorCurves:
    """Posterior of the real objective and of its gradient at every grid point (1-D model)."""
    function = model.posterior(grid.reshape(-1, 1), source=REAL)
    gradients = [model.gradient_posterior([float(t)]) for t in grid]
    return PosteriorCurves(
        theta=grid.copy(),
        mean=function.mean.numpy(),
        std=function.variance.sqrt().numpy(),
        gradient_mean=np.array([float(g.mean[0]) for g in gradients]),
        gradient_std=np.array([math.sqrt(max(float(g.covariance[0, 0]), 0.0)) for g in gradients]),
    )


# ---------------------------------------------------------------------------- Fig. confidence
@dataclass(frozen=True)
class ConfidenceCase:
    """One toy gradient belief ∇F ~ N(mean, covariance) and its improvement confidence.

    Attributes:
        name: "a" or "b".
        mean: `2` mean μ.
        covariance: `2 x 2` covariance Σ.
        threshold: (Lη/2)‖μ‖, the projection ⟨μ/‖μ‖, g⟩ a true gradient g must exceed.
        probability: improvement confidence per convention ("reference", "corrected").
        grid_x, grid_y: `m x m` grid of gradient vectors g for the density contours.
        density: `m x m` density of N(μ, Σ) on the grid.
        mahalanobis: `m x m` Mahalanobis distance of each grid point from μ.
        improves: `m x m` mask of the g for which the step η·μ improves f (Lemma 1).
    """

    name: str
    mean: np.ndarray
    covariance: np.ndarray
    threshold: float
    probability: dict[str, float]
    grid_x: np.ndarray = field(repr=False)
    grid_y: np.ndarray = field(repr=False)
    density: np.ndarray = field(repr=False)
    mahalanobis: np.ndarray = field(repr=False)
    improves: np.ndarray = field(repr=False)


TOY_GRADIENTS = {
    "a": (np.array([0.8, 0.8]), 0.3 * np.eye(2)),
    "b": (np.array([0.1, 0.1]), 0.1 * np.eye(2)),
}


def confidence_cases(
    lipschitz_eta: float = 1.0, resolution: int = 241, extent: float = 3.5
) -> list[ConfidenceCase]:
    """The two toy gradient beliefs of the paper with their improvement confidences.

    The step is s = η·μ and L·η = `lipschitz_eta`, so `improvement_probability` is called with
    step μ and L = `lipschitz_eta` (η = 1 without loss of generality).

    Args:
        lipschitz_eta: the product L·η (the paper's 1).
        resolution: grid points per axis.
        extent: half-width of the grid in standard deviations around the mean.
    """
    cases = []
    for name, (mean, covariance) in TOY_GRADIENTS.items():
        probability = {
            convention: improvement_probability(mean, covariance, mean, lipschitz_eta, convention)
            for convention in CONVENTIONS
        }
        half = extent * math.sqrt(float(np.max(np.diag(covariance))))
        axis_x = np.linspace(mean[0] - half, mean[0] + half, resolution)
        axis_y = np.linspace(mean[1] - half, mean[1] + half, resolution)
        grid_x, grid_y = np.meshgrid(axis_x, axis_y)
        offsets = np.stack([grid_x - mean[0], grid_y - mean[1]], axis=-1)
        precision = np.linalg.inv(covariance)
        squared = np.einsum("...i,ij,...j->...", offsets, precision, offsets)
        density = np.exp(-0.5 * squared) / (2.0 * math.pi * math.sqrt(np.linalg.det(covariance)))
        norm = float(np.linalg.norm(mean))
        threshold = 0.5 * lipschitz_eta * norm
        projection = (grid_x * mean[0] + grid_y * mean[1]) / norm
        cases.append(
            ConfidenceCase(
                name=name,
                mean=mean.copy(),
                covariance=covariance.copy(),
                threshold=threshold,
                probability=probability,
                grid_x=grid_x,
                grid_y=grid_y,
                density=density,
                mahalanobis=np.sqrt(squared),
                improves=projection > threshold,
            )
        )
    return cases


# ---------------------------------------------------------------------------- Fig. multi-fidelity
@dataclass(frozen=True)
class ModelState:
    """A model's data and its posterior curves, with the gradient belief at θ*."""

    data: Data
    curves: PosteriorCurves
    theta_star: float
    gradient_mean_at_theta_star: float
    gradient_std_at_theta_star: float


def _state(model: MultiSourceDerivativeGP, grid: np.ndarray, theta_star: float) -> ModelState:
    belief = model.gradient_posterior([theta_star])
    return ModelState(
        data=Data.of(model),
        curves=posterior_curves(model, grid),
        theta_star=theta_star,
        gradient_mean_at_theta_star=float(belief.mean[0]),
        gradient_std_at_theta_star=math.sqrt(max(float(belief.covariance[0, 0]), 0.0)),
    )


@dataclass(frozen=True)
class MultiFidelityResult:
    """Posterior before and after two test queries from either source.

    Attributes:
        initial: model on the initial data (one robot evaluation of θ0).
        simulator: initial data plus the test queries on the simulator.
        robot: initial data plus the same test queries on the robot.
        queries: the test query locations (0.5, 0.7).
        settings: the hyperparameters used.
    """

    settings: ToySettings
    initial: ModelState
    simulator: ModelState
    robot: ModelState
    queries: tuple[float, ...]


def multi_fidelity_queries(settings: ToySettings | None = None) -> MultiFidelityResult:
    """Fig. "Multi-fidelity queries": the same two queries from the simulator or the robot.

    The initial data set is the robot's evaluation of θ0, which S-HCI-GIBO makes before its
    first query (so this is also column (a) of the optimization figure). An observation at θ0
    itself carries no information about f'(θ0) under an SE kernel; the prior gradient
    uncertainty at θ0 is therefore unchanged by it.
    """
    settings = settings or ToySettings()
    rng = np.random.default_rng(settings.seed)
    grid = settings.grid
    start = np.array([settings.theta0])
    start_source = np.array([REAL])
    start_value = _observe(start, start_source, settings.noise, rng)
    queries = np.array(TEST_QUERIES)
    # One set of noise draws for both sources, so the two panels differ only by the source.
    epsilon = math.sqrt(settings.noise) * rng.standard_normal(queries.shape[0])
    states = {}
    for name, source, exact in (
        ("simulator", SIM, simulator(queries)),
        ("robot", REAL, objective(queries)),
    ):
        model = settings.model(
            np.concatenate([start, queries]),
            np.concatenate([start_value, exact + epsilon]),
            np.concatenate([start_source, np.full(queries.shape, source)]),
        )
        states[name] = _state(model, grid, settings.theta0)
    initial = settings.model(start, start_value, start_source)
    return MultiFidelityResult(
        settings=settings,
        initial=_state(initial, grid, settings.theta0),
        simulator=states["simulator"],
        robot=states["robot"],
        queries=TEST_QUERIES,
    )


# ---------------------------------------------------------------------------- Fig. S-HCI-GIBO run
@dataclass(frozen=True)
class ToldEvaluation:
    """One told evaluation of the run: what was asked, and θ* before and after the tell.

    θ* changes inside a tell when that evaluation completed an update (its step was taken).
    """

    index: int
    theta: float
    source: str
    role: str
    update: int
    value: float
    theta_star_before: float
    theta_star_after: float

    @property
    def stepped(self) -> bool:
        """Whether a policy update's step followed this evaluation."""
        return self.theta_star_after != self.theta_star_before


@dataclass(frozen=True)
class UpdateSummary:
    """One completed policy update of the run.

    Attributes:
        index: update number (0-based).
        theta: θ* before the step.
        sim_queries, real_queries: design queries per source (the robot's evaluation of θ*,
            made at the start of every update, is not counted here).
        probability: improvement probability when the querying stopped.
        committed: whether the commitment (not the query cap) ended the querying.
        step: the step taken, θ* ← θ* + step.
    """

    index: int
    theta: float
    sim_queries: int
    real_queries: int
    probability: float
    committed: bool
    step: float


@dataclass(frozen=True)
class Snapshot:
    """The optimizer's state after one tell.

    Attributes:
        events: number of evaluations told so far.
        theta_star: current θ*.
        state: model data and posterior curves (the real objective and its gradient).
        information_real, information_sim: GI(θ) of a real and of a sim candidate at the grid
            points for the gradient at θ* (`GradientInformation(model, θ*)(grid, source)`).
        explained: Tr Σ'_prior − Tr Σ'(D), the part of GI the data already explain.
        box: the local query box (θ* ± δ) ∩ [0, 1] the next query is chosen from.
        next_query: the design query the optimizer asked next, if the next ask was one (not
            the robot's evaluation of a new θ*).
    """

    events: int
    theta_star: float
    state: ModelState
    information_real: np.ndarray
    information_sim: np.ndarray
    explained: float
    box: tuple[float, float]
    next_query: ToldEvaluation | None

    def best_gain(self, source: int) -> float:
        """Largest trace reduction Tr Σ'(D) − Tr Σ'(D ∪ {x}) of a grid candidate in the box.

        For the simulator this is the quantity the corrected SimToReal rule compares with β.
        """
        grid = self.state.curves.theta
        information = self.information_sim if source == SIM else self.information_real
        inside = (grid >= self.box[0]) & (grid <= self.box[1])
        return float(information[inside].max()) - self.explained


@dataclass(frozen=True)
class ShciGiboRun:
    """A 1-D S-HCI-GIBO run driven by ask/tell, with a snapshot after every tell."""

    settings: ToySettings
    events: list[ToldEvaluation]
    updates: list[UpdateSummary]
    snapshots: list[Snapshot]

    def figure_snapshots(self) -> dict[str, Snapshot]:
        """The five states the paper's figure shows, keyed by a short label.

        "initial": after the robot's evaluation of θ0; "sim 1", "sim 2": after the first two
        sim queries; "update 1", "update 2": after the first two tells that moved θ*.
        """
        chosen = {"initial": self.snapshots[0]}
        sims = [e.index for e in self.events if e.source == "sim" and e.update == 0][:2]
        for number, index in enumerate(sims, start=1):
            chosen[f"sim {number}"] = self.snapshots[index]
        moves = [e.index for e in self.events if e.stepped]
        for number, index in enumerate(moves[:2], start=1):
            chosen[f"update {number}"] = self.snapshots[index]
        return chosen


def _snapshot(
    model: MultiSourceDerivativeGP,
    theta_star: float,
    told: int,
    next_event: ToldEvaluation | None,
    settings: ToySettings,
) -> Snapshot:
    """The state after `told` evaluations; `next_event` is the evaluation asked next."""
    grid = settings.grid
    information = GradientInformation(model, [theta_star])
    candidates = grid.reshape(-1, 1)
    return Snapshot(
        events=told,
        theta_star=theta_star,
        state=_state(model, grid, theta_star),
        information_real=information(candidates, REAL).numpy(),
        information_sim=information(candidates, SIM).numpy(),
        explained=information.explained,
        box=(max(theta_star - settings.delta, 0.0), min(theta_star + settings.delta, 1.0)),
        next_query=next_event if next_event is not None and next_event.role == "query" else None,
    )


def shci_gibo_run(settings: ToySettings | None = None) -> ShciGiboRun:
    """Fig. "Visualization of the S-HCI-GIBO optimization process": a real ask/tell run.

    `simtune.SHCIGIBO` (corrected convention, maximizing f on [0, 1]) is driven for
    `settings.n_updates` policy updates; every ask is answered with a noisy f or f_sim value.
    """
    settings = settings or ToySettings()
    rng = np.random.default_rng(settings.seed)
    optimizer = SHCIGIBO(
        np.array([settings.theta0]),
        lengthscale=settings.lengthscale,
        outputscale=settings.outputscale,
        noise=settings.noise,
        sim_lengthscale=settings.gap_lengthscale,
        sim_outputscale=settings.gap_outputscale,
        bounds=([0.0], [1.0]),
        eta=settings.eta,
        delta=settings.delta,
        beta=settings.beta,
        alpha=settings.alpha,
        lipschitz=settings.lipschitz,
        # The figure illustrates Lemma 1 with the toy's true curvature bound L = 4π², with the
        # published update structure (θ* evaluated at every update, full steps).
        commitment="heuristic",
        step_halvings=0,
        uncommitted="step",
        shorter_steps="eager",
        evaluate_incumbent=True,
        max_queries_per_step=settings.max_queries_per_step,
        convention="corrected",
        direction="maximize",
        seed=settings.seed,
    )
    events: list[ToldEvaluation] = []
    states: list[tuple[MultiSourceDerivativeGP, float]] = []
    while True:
        query = optimizer.ask()
        if query.update >= settings.n_updates:
            break
        theta = query.theta.copy()
        before = float(optimizer.theta[0])
        source = np.array([SOURCE_INDEX[query.source]])
        value = float(_observe(theta, source, settings.noise, rng)[0])
        optimizer.tell(query, value)
        events.append(
            ToldEvaluation(
                index=len(events),
                theta=float(theta[0]),
                source=query.source,
                role=query.role,
                update=query.update,
                value=value,
                theta_star_before=before,
                theta_star_after=float(optimizer.theta[0]),
            )
        )
        states.append((optimizer.model, float(optimizer.theta[0])))
    snapshots = [
        _snapshot(
            model,
            theta_star,
            index + 1,
            events[index + 1] if index + 1 < len(events) else None,
            settings,
        )
        for index, (model, theta_star) in enumerate(states)
    ]
    updates = [
        UpdateSummary(
            index=record.index,
            theta=float(record.theta[0]),
            sim_queries=record.queries.get("sim", 0),
            real_queries=record.queries.get("real", 0),
            probability=math.nan if record.probability is None else float(record.probability),
            committed=record.committed,
            step=float(record.step[0]),
        )
        for record in optimizer.updates
        if record.step is not None
    ]
    return ShciGiboRun(settings, events, updates, snapshots)
