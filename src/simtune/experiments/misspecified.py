"""Calibration of the HCI commitment under hyperparameter misspecification (exact GP objectives).

`simtune bench calibration --misspecified` (docs/synthetic.md, "Calibration under
misspecification"). The objective is an *exact* sample path of a GP, drawn lazily: every value
asked for is drawn jointly from the GP conditioned on every value drawn before, so the
optimizer sees precisely a draw from the prior it is told about when its hyperparameters are
the true ones. Telling it wrong hyperparameters (lengthscales, signal variance or noise times a
factor) then measures how the stated improvement probability of a committed step degrades
with the misspecification; the zero-tuning path (`hyperparameters="simulator"`) fits them from
the biased simulator instead.

Generator (:class:`LazyGP`, :class:`MisspecifiedProblem`; written here, independent of the
synthetic benchmark's posterior-mean generator in :mod:`simtune.tasks.synthetic`):
    k(x, x')     σ² exp(−½ Σ_j (x_j − x'_j)²/l_j²)               SE-ARD on [0, 1]^d
    f            LazyGP(l, σ² = 1)                                the robot's latent objective
    g            LazyGP(l, σ² = gap_variance = 0.2), independent  the sim-to-real gap
    real(θ)      f(θ) + ε,          ε ~ N(0, noise_sd²), noise_sd = 0.1
    sim(θ)       f(θ) + g(θ) + ε'   ε' independent of ε
    l_j          ~ U(2·l(d)·0.7, 2·l(d)·1.3) independently, l(d) the synthetic benchmark's
                 lengthscale scale (:func:`simtune.tasks.synthetic.lengthscale_bounds`): the same
                 scale as the synthetic objectives, l_j ∈ [0.29, 0.54] at d = 8 and
                 [0.47, 0.87] at d = 20, so f varies about equally over the cube in every d
    x0           0.5·1 (the centre, as on the synthetic benchmark); bounds [0, 1]^d
Draws are float64 with a jitter 1e-10·σ² on the diagonal and an incremental (block) Cholesky
factor, so a new point costs O(N²) for N points drawn so far; an exact repeat is served from a
cache, and a nearly coincident point cannot break the factorization (its Schur complement is
floored at the jitter). Seeds: the lengthscales depend on (objective index, d) only; the sample
paths of f and g and the noise also on the run seed. A lazily drawn path depends on the order of
the questions asked, so two methods on "the same" objective index see the same lengthscales
but different (equally distributed) sample paths; that is immaterial for calibration, where
every run is an exact draw from the prior.

What the optimizer is told (row of the grid, :data:`ROWS`): the true l·c_l, σ² = 1·c_f and
noise variance noise_sd²·c_n; S-HCI-GIBO also the gap lengthscales l·c_l, gap variance
gap_variance·c_f, simulator noise = the told noise, and β = 1/d (the synthetic benchmark's
corrected setting). Everything else is the corrected convention's defaults: bounds [0, 1]^d,
α = 0.95, η = 0.25, δ = 0.2, window 5·d, the optimizer's default commitment rule unless
`commitment` is given (passed through unchanged). `path="simulator"`: nothing is told,
`hyperparameters="simulator"` fits l, σ², noise, δ (and β, the gap) from the simulator.

Record (consumed by :func:`simtune.experiments.calibration.calibration_table` and
:func:`~simtune.experiments.calibration.reliability`): `steps` holds one entry per finished
policy update with a step, its true change f(θ + s) − f(θ) taken from the same sample path
(noise-free); `values[k]` is f at the optimizer's θ* after k robot evaluations. `f_max` is the
largest latent f value drawn anywhere in the run (robot and simulator queries, every θ*, every
step's end points): a lower bound of the path's maximum, so the solution-accuracy columns are
relative to the best point seen, not to the true optimum, and are not comparable with the
synthetic benchmark's; the calibration columns do not use it.

Result files: `<out>/<method>/<commitment or "default">/<row>/d<dd>/f<iii>-s<seed>.json`.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "GAP_VARIANCE",
    "METHODS",
    "NOISE_SD",
    "ROWS",
    "LazyGP",
    "MisspecifiedProblem",
    "calibration_rows",
    "job_label",
    "job_path",
    "jobs_with_paths",
    "misspecified_config",
    "normalize_job",
    "plan_misspecified",
    "reliability_panels",
    "row_label",
    "row_name",
    "run_misspecified",
]

#: Observation noise standard deviation of both sources.
NOISE_SD = 0.1
#: Prior variance of the sim-to-real gap g (σ_f² = 1).
GAP_VARIANCE = 0.2
#: Relative jitter on the kernel's diagonal (times σ²).
JITTER = 1e-10
#: Rows per block of the blocked forward substitution (:meth:`LazyGP._schur`).
SOLVE_BLOCK = 256
#: Methods of this benchmark.
METHODS = ("hci-gibo", "s-hci-gibo")
#: The misspecification grid, in report order: row name -> job fields it sets.
ROWS: dict[str, dict[str, Any]] = {
    "l0.67": {"lengthscale_factor": 0.67},
    "l1": {},
    "l1.1": {"lengthscale_factor": 1.1},
    "l1.25": {"lengthscale_factor": 1.25},
    "l1.5": {"lengthscale_factor": 1.5},
    "f0.5": {"outputscale_factor": 0.5},
    "f2": {"outputscale_factor": 2.0},
    "n0.1": {"noise_factor": 0.1},
    "n10": {"noise_factor": 10.0},
    "simulator": {"path": "simulator"},
}
#: Panels of the reliability diagram: rows shown together (the well-specified "l1" in each).
FAMILIES: dict[str, tuple[str, ...]] = {
    "lengthscale": ("l0.67", "l1", "l1.1", "l1.25", "l1.5"),
    "signal & noise": ("l1", "f0.5", "f2", "n0.1", "n10"),
    "zero tuning": ("l1", "simulator"),
}
PATHS = ("told", "simulator")
#: Safety cap on simulator evaluations per robot evaluation: a run that would exceed
#: `SIM_CAP_PER_REAL · budget` in all stops early with stop_reason "max_sim_evaluations" (the
#: lazy GP's memory grows as N²; runs measured at d = 8 used about 2-10 per robot evaluation).
SIM_CAP_PER_REAL = 40
#: The defaults of a job's optional fields.
JOB_DEFAULTS: dict[str, Any] = {
    "index": 0,
    "seed": 0,
    "budget": 100,
    "lengthscale_factor": 1.0,
    "outputscale_factor": 1.0,
    "noise_factor": 1.0,
    "path": "told",
    "commitment": None,
    "mean": None,
    "mean_sd": None,
    "noise_sd": NOISE_SD,
    "gap_variance": GAP_VARIANCE,
}
#: The configuration keywords a "told" job sets from the truth (recorded as `told`).
TOLD_KEYS = (
    "lengthscale",
    "outputscale",
    "noise",
    "sim_lengthscale",
    "sim_outputscale",
    "sim_noise",
    "beta",
)
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")


# ---------------------------------------------------------------------------------- generator
def _seed_sequence(seed: Any) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        return seed
    entropy = [int(s) for s in np.atleast_1d(seed)]
    if any(s < 0 for s in entropy):
        raise ValueError(f"seed must be non-negative, got {seed!r}")
    return np.random.SeedSequence(entropy)


class LazyGP:
    """An exact sample path of a zero-mean GP with SE-ARD kernel on [0, 1]^d, drawn lazily.

    k(x, x') = σ² exp(−½ Σ_j (x_j − x'_j)²/l_j²). :meth:`values` draws the values at new points
    jointly from the GP conditioned on every value drawn before, so all values ever returned are
    one joint draw (with a jitter `jitter·σ²` on the diagonal). Internally y = L z with L the
    Cholesky factor of K + jitter·σ²·I over the drawn points and z standard normal; new points
    extend L by a block (O(N²) per point). Exact repeats (bitwise, −0 = +0) return the cached
    value; near repeats get the conditional draw, whose variance is floored at the jitter.

    Args:
        dim: d.
        lengthscale: l, scalar or `d`.
        outputscale: σ².
        seed: int, sequence of ints or `numpy.random.SeedSequence` of the generator.
        jitter: relative jitter (times σ²).
    """

    def __init__(
        self,
        dim: int,
        lengthscale: Any,
        outputscale: float = 1.0,
        seed: Any = 0,
        *,
        jitter: float = JITTER,
    ) -> None:
        if isinstance(dim, bool) or int(dim) != dim or dim < 1:
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        self.dim = int(dim)
        scales = np.broadcast_to(np.asarray(lengthscale, dtype=np.float64), (self.dim,)).copy()
        if not np.all(np.isfinite(scales) & (scales > 0)):
            raise ValueError(f"lengthscales must be positive and finite, got {scales.tolist()}")
        if not (math.isfinite(outputscale) and outputscale > 0):
            raise ValueError(f"outputscale must be positive and finite, got {outputscale!r}")
        if not (math.isfinite(jitter) and jitter > 0):
            raise ValueError(f"jitter must be positive and finite, got {jitter!r}")
        self.lengthscale = scales
        self.lengthscale.flags.writeable = False
        self.outputscale = float(outputscale)
        self.jitter = float(jitter) * self.outputscale
        self.rng = np.random.default_rng(_seed_sequence(seed))
        self._n = 0
        self._X = np.empty((0, self.dim))
        self._L = np.empty((0, 0))
        self._z = np.empty(0)
        self._y = np.empty(0)
        self._index: dict[bytes, int] = {}
        #: Seconds spent drawing (kernel, solves, factor updates).
        self.seconds = 0.0

    def __len__(self) -> int:
        return self._n

    @property
    def points(self) -> np.ndarray:
        """The drawn points, `N x d` (a copy), in draw order."""
        return self._X[: self._n].copy()

    @property
    def drawn(self) -> np.ndarray:
        """The drawn values, `N` (a copy), aligned with :attr:`points`."""
        return self._y[: self._n].copy()

    @property
    def cholesky(self) -> np.ndarray:
        """The lower Cholesky factor of k(points, points) + jitter·σ²·I (a copy)."""
        return self._L[: self._n, : self._n].copy()

    def kernel(self, A: Any, B: Any) -> np.ndarray:
        """k(A, B), `m x n`."""
        a = np.asarray(A, dtype=np.float64).reshape(-1, self.dim) / self.lengthscale
        b = np.asarray(B, dtype=np.float64).reshape(-1, self.dim) / self.lengthscale
        squared = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
        return self.outputscale * np.exp(-0.5 * np.maximum(squared, 0.0))

    def max_drawn(self) -> float:
        """The largest value drawn so far (−inf before any)."""
        return float(self._y[: self._n].max()) if self._n else -math.inf

    def values(self, X: Any) -> np.ndarray:
        """Values at the rows of `X` (`m x d`, or one point `d`), drawn where new: `m`."""
        points = self._points(X)
        rows = [self._key(row) for row in points]
        fresh: dict[bytes, np.ndarray] = {}
        for key, row in zip(rows, points, strict=True):
            if key not in self._index and key not in fresh:
                fresh[key] = row
        if fresh:
            start = time.perf_counter()
            self._draw(np.array(list(fresh.values())) + 0.0)
            self.seconds += time.perf_counter() - start
        return np.array([self._y[self._index[key]] for key in rows])

    def __call__(self, x: Any) -> Any:
        """f(x): a float for one point `d`, an array for `m x d`."""
        array = np.asarray(x, dtype=np.float64)
        values = self.values(array)
        return float(values[0]) if array.ndim == 1 else values

    def conditional(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of the next draw at `X` given every value drawn (nothing is drawn).

        The covariance is that of the draw: k(X, X) + jitter·σ²·I − k(X, D) (K_D + jitter·σ²·I)⁻¹
        k(D, X) for the drawn points D.
        """
        points = self._points(X)
        L21, S = self._schur(points)
        return L21 @ self._z[: self._n], S

    # ------------------------------------------------------------------ internals
    def _points(self, X: Any) -> np.ndarray:
        points = np.asarray(X, dtype=np.float64)
        if points.ndim == 1:
            points = points.reshape(1, -1)
        if points.ndim != 2 or points.shape[1] != self.dim:
            raise ValueError(f"points must be m x {self.dim}, got shape {np.shape(X)}")
        if not np.all(np.isfinite(points)):
            raise ValueError("points must be finite")
        return points

    @staticmethod
    def _key(row: np.ndarray) -> bytes:
        return (np.ascontiguousarray(row, dtype=np.float64) + 0.0).tobytes()

    def _schur(self, new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(L21, S): the new rows of the factor before the diagonal block, and the Schur
        complement of the drawn points in the joint kernel matrix (jitter included)."""
        from scipy.linalg import solve_triangular

        n, k = self._n, new.shape[0]
        K22 = self.kernel(new, new) + self.jitter * np.eye(k)
        if n == 0:
            return np.empty((k, 0)), K22
        # Forward substitution L11 L21ᵀ = K12 by row blocks of the (over-allocated) factor:
        # LAPACK would copy the non-contiguous N x N slice at every call.
        K12 = self.kernel(self._X[:n], new)
        solved = np.empty_like(K12)
        for r0 in range(0, n, SOLVE_BLOCK):
            r1 = min(n, r0 + SOLVE_BLOCK)
            rhs = K12[r0:r1] - self._L[r0:r1, :r0] @ solved[:r0]
            solved[r0:r1] = solve_triangular(
                self._L[r0:r1, r0:r1], rhs, lower=True, check_finite=False
            )
        L21 = solved.T
        S = K22 - L21 @ L21.T
        return L21, 0.5 * (S + S.T)

    def _draw(self, new: np.ndarray) -> None:
        k = new.shape[0]
        L21, S = self._schur(new)
        try:
            L22 = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            if k > 1:  # near-coincident points within the block: one at a time
                for row in new:
                    self._draw(row.reshape(1, -1))
                return
            L22 = np.sqrt(np.maximum(S, self.jitter))
        if k == 1 and not L22[0, 0] > 0:
            L22 = np.sqrt(np.maximum(S, self.jitter))
        n = self._n
        self._reserve(n + k)
        z = self.rng.standard_normal(k)
        y = L21 @ self._z[:n] + L22 @ z
        self._L[n : n + k, :n] = L21
        self._L[n : n + k, n : n + k] = L22
        self._X[n : n + k] = new
        self._z[n : n + k] = z
        self._y[n : n + k] = y
        for offset, row in enumerate(new):
            self._index[self._key(row)] = n + offset
        self._n = n + k

    def _reserve(self, size: int) -> None:
        capacity = self._X.shape[0]
        if size <= capacity:
            return
        capacity = max(size, capacity + capacity // 2, 64)
        n = self._n
        X, L, z, y = (
            np.empty((capacity, self.dim)),
            np.zeros((capacity, capacity)),
            np.empty(capacity),
            np.empty(capacity),
        )
        X[:n], L[:n, :n], z[:n], y[:n] = self._X[:n], self._L[:n, :n], self._z[:n], self._y[:n]
        self._X, self._L, self._z, self._y = X, L, z, y


class MisspecifiedProblem:
    """Robot and simulator on one exact GP objective (see the module docstring).

    Attributes:
        dim, x0, bounds: d, 0.5·1 and ([0]^d, [1]^d).
        lengthscales: the true l (drawn from (seed, d)).
        f, gap: the :class:`LazyGP` of the objective and of the sim-to-real gap (from
            (seed, d, run)).
        noise: the generator of both sources' noise, in call order.
    """

    direction = "maximize"

    def __init__(
        self,
        dim: int,
        seed: int,
        noise_sd: float = NOISE_SD,
        gap_variance: float = GAP_VARIANCE,
        *,
        run: int = 0,
    ) -> None:
        from simtune.tasks.synthetic.lengthscales import lengthscale_bounds

        if not (math.isfinite(noise_sd) and noise_sd >= 0):
            raise ValueError(f"noise_sd must be finite and >= 0, got {noise_sd!r}")
        if not (math.isfinite(gap_variance) and gap_variance > 0):
            raise ValueError(f"gap_variance must be positive, got {gap_variance!r}")
        self.dim = int(dim)
        self.seed, self.run = int(seed), int(run)
        self.noise_sd, self.gap_variance = float(noise_sd), float(gap_variance)
        low, high = lengthscale_bounds(self.dim)
        scales = np.random.default_rng(_seed_sequence([self.seed, self.dim, 0]))
        self.lengthscales = scales.uniform(low, high, size=self.dim)
        streams = _seed_sequence([self.seed, self.dim, 1, self.run]).spawn(3)
        self.f = LazyGP(self.dim, self.lengthscales, 1.0, streams[0])
        self.gap = LazyGP(self.dim, self.lengthscales, self.gap_variance, streams[1])
        self.noise = np.random.default_rng(streams[2])
        self.x0 = np.full(self.dim, 0.5)
        self.bounds = (np.zeros(self.dim), np.ones(self.dim))

    def real(self, theta: Any) -> float:
        """A noisy robot observation f(θ) + ε."""
        return self.f(self._theta(theta)) + self.noise_sd * float(self.noise.standard_normal())

    def sim(self, theta: Any) -> float:
        """A noisy simulator observation f(θ) + g(θ) + ε."""
        theta = self._theta(theta)
        value = self.f(theta) + self.gap(theta)
        return value + self.noise_sd * float(self.noise.standard_normal())

    def score(self, theta: Any) -> float:
        """The noise-free f(θ) (drawn from the same path if new)."""
        return self.f(self._theta(theta))

    def _theta(self, theta: Any) -> np.ndarray:
        array = np.asarray(theta, dtype=np.float64).reshape(-1)
        if array.shape != (self.dim,):
            raise ValueError(f"theta must have {self.dim} entries, got shape {np.shape(theta)}")
        return array


# ---------------------------------------------------------------------------------- jobs
def normalize_job(job: Mapping[str, Any]) -> dict[str, Any]:
    """A job dictionary with every field (defaults :data:`JOB_DEFAULTS`), validated.

    Required: `method` (:data:`METHODS`) and `dim`. Factors are floats; `commitment` is None or
    a rule name passed through to the optimizer. With `path="simulator"` the factors must be 1.
    A `row` field (the grid's name, :data:`ROWS`) is accepted and checked against the rest.
    """
    unknown = set(job) - {*JOB_DEFAULTS, "method", "dim", "row"}
    if unknown:
        raise ValueError(f"unknown job fields {sorted(unknown)}")
    if job.get("method") not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {job.get('method')!r}")
    if "dim" not in job:
        raise ValueError("a job needs dim")
    out: dict[str, Any] = {"method": job["method"], "dim": int(job["dim"])}
    for key, default in JOB_DEFAULTS.items():
        out[key] = job.get(key, default)
    for key in ("index", "seed", "budget"):
        value = out[key]
        if isinstance(value, bool) or int(value) != value or value < 0:
            raise ValueError(f"{key} must be a non-negative integer, got {value!r}")
        out[key] = int(value)
    if out["dim"] < 1:
        raise ValueError(f"dim must be positive, got {out['dim']}")
    for key in ("lengthscale_factor", "outputscale_factor", "noise_factor"):
        value = float(out[key])
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{key} must be positive and finite, got {out[key]!r}")
        out[key] = value
    out["noise_sd"], out["gap_variance"] = float(out["noise_sd"]), float(out["gap_variance"])
    if out["path"] not in PATHS:
        raise ValueError(f"path must be one of {PATHS}, got {out['path']!r}")
    if out["path"] == "simulator" and any(
        out[key] != 1.0 for key in ("lengthscale_factor", "outputscale_factor", "noise_factor")
    ):
        raise ValueError("path='simulator' tells no hyperparameters: its factors must be 1")
    commitment = out["commitment"]
    if commitment is not None and not (
        isinstance(commitment, str) and _SAFE_NAME.match(commitment)
    ):
        raise ValueError(f"commitment must be None or a rule name, got {commitment!r}")
    if "row" in job and row_name(out) != job["row"]:
        raise ValueError(f"row {job['row']!r} does not match the job's factors ({row_name(out)})")
    return out


def row_name(job: Mapping[str, Any]) -> str:
    """The grid name of a job's misspecification, e.g. "l1.25", "f0.5", "simulator" (the
    well-specified job: "l1"; several factors joined by "+", e.g. "l1.25+n10")."""
    if job.get("path", "told") == "simulator":
        return "simulator"
    parts = [
        f"{prefix}{float(job.get(key, 1.0)):g}"
        for prefix, key in (
            ("l", "lengthscale_factor"),
            ("f", "outputscale_factor"),
            ("n", "noise_factor"),
        )
        if float(job.get(key, 1.0)) != 1.0
    ]
    return "+".join(parts) or "l1"


def row_label(job: Mapping[str, Any]) -> str:
    """The readable name of a job's misspecification, e.g. "l×1.25", "σ_f²×0.5", "noise×10"."""
    if job.get("path", "told") == "simulator":
        return "simulator"
    parts = [
        f"{prefix}×{float(job.get(key, 1.0)):g}"
        for prefix, key in (
            ("l", "lengthscale_factor"),
            ("σ_f²", "outputscale_factor"),
            ("noise", "noise_factor"),
        )
        if float(job.get(key, 1.0)) != 1.0
    ]
    return " ".join(parts) or "l×1"


def job_label(job: Mapping[str, Any]) -> str:
    """E.g. "hci-gibo l×1.25", "s-hci-gibo simulator", "hci-gibo l×1 {exact}"."""
    label = f"{job['method']} {row_label(job)}"
    return f"{label} {{{job['commitment']}}}" if job.get("commitment") else label


def job_path(job: Mapping[str, Any], out: Path) -> Path:
    """Result file of a (normalized) job under `out`."""
    return (
        Path(out)
        / job["method"]
        / (job.get("commitment") or "default")
        / row_name(job)
        / f"d{int(job['dim']):02d}"
        / f"f{int(job['index']):03d}-s{int(job['seed'])}.json"
    )


def plan_misspecified(
    methods: Sequence[str] = METHODS,
    dims: Sequence[int] = (8, 20),
    functions: int = 10,
    budget: int = 100,
    *,
    rows: Sequence[str] | None = None,
    commitments: Sequence[str | None] = (None,),
    seeds: Sequence[int] = (0,),
    first: int = 0,
) -> list[dict[str, Any]]:
    """Every job of the grid: rows (names of :data:`ROWS`, default all) × methods × commitment
    rules (None: the optimizer's default) × dims × objectives `first`, …, `first + functions
    − 1` × seeds, objective-major."""
    names = list(ROWS) if rows is None else list(rows)
    unknown = [name for name in names if name not in ROWS]
    if unknown:
        raise ValueError(f"unknown rows {unknown}; choose from {list(ROWS)}")
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ValueError(f"unknown methods {bad}; choose from {list(METHODS)}")
    jobs = []
    for dim in dims:
        for index in range(int(first), int(first) + functions):
            for seed in seeds:
                for method in methods:
                    for commitment in commitments:
                        for name in names:
                            jobs.append(
                                normalize_job(
                                    {
                                        "method": method,
                                        "dim": dim,
                                        "index": index,
                                        "seed": seed,
                                        "budget": budget,
                                        "commitment": commitment,
                                        **ROWS[name],
                                    }
                                )
                            )
    return jobs


def jobs_with_paths(jobs: Iterable[Mapping[str, Any]], out: Path) -> list[tuple[dict, Path]]:
    """(job, result path) pairs for :func:`simtune.experiments.sweep.run_sweep`."""
    pairs = []
    for job in jobs:
        normal = normalize_job(job)
        pairs.append((normal, job_path(normal, out)))
    return pairs


# ---------------------------------------------------------------------------------- runner
def misspecified_config(job: Mapping[str, Any], problem: MisspecifiedProblem) -> Any:
    """The optimizer configuration (`METHODS[method].Config`) of a normalized job."""
    from simtune.optimizers import METHODS as OPTIMIZERS

    d = problem.dim
    keywords: dict[str, Any] = {
        "bounds": problem.bounds,
        "convention": "corrected",
        "alpha": 0.95,
        "eta": 0.25,
        "seed": int(job["seed"]),
    }
    if job["path"] == "simulator":
        keywords["hyperparameters"] = "simulator"
    else:
        lengthscale = problem.lengthscales * job["lengthscale_factor"]
        noise = problem.noise_sd**2 * job["noise_factor"]
        keywords.update(
            lengthscale=lengthscale,
            outputscale=1.0 * job["outputscale_factor"],
            noise=noise,
            mean=0.0,  # the truth: f is a zero-mean GP (a job's `mean` overrides it)
            delta=0.2,
        )
        if job["method"] == "s-hci-gibo":
            keywords.update(
                sim_lengthscale=lengthscale,
                sim_outputscale=problem.gap_variance * job["outputscale_factor"],
                sim_noise=noise,
                beta=1.0 / d,
            )
    if job["commitment"] is not None:
        keywords["commitment"] = job["commitment"]
    for key in ("mean", "mean_sd"):
        if job.get(key) is not None:
            keywords[key] = job[key]
    return OPTIMIZERS[job["method"]].Config(**keywords)


def run_misspecified(job: Mapping[str, Any]) -> dict[str, Any]:
    """Run one job (top-level, for pool workers) and return its record (module docstring).

    The optimizer is driven through ask/tell: robot queries go to `problem.real`, simulator
    queries (source "sim": S-HCI-GIBO's, and the simulator fit of `path="simulator"`) to
    `problem.sim`, until `budget` robot evaluations.
    """
    from simtune.experiments.synthetic import step_outcomes, two_point_returns
    from simtune.optimizers import make_optimizer
    from simtune.storage.replay import installed_versions

    start = time.perf_counter()
    job = normalize_job(job)
    problem = MisspecifiedProblem(
        job["dim"], job["index"], job["noise_sd"], job["gap_variance"], run=job["seed"]
    )
    config = misspecified_config(job, problem)
    optimizer = make_optimizer(job["method"], x0=problem.x0, **config.arguments())
    unknown = [s for s in optimizer.sources if s not in ("real", "sim")]
    if unknown:
        raise ValueError(f"{job['method']} asks for sources {unknown}; this problem has real, sim")
    budget = job["budget"]
    sim_cap = SIM_CAP_PER_REAL * max(budget, 1)
    values = [problem.score(problem.x0)]
    sims, n_sim, n_real = [], 0, 0
    decision = 0.0
    stop_reason = "budget"
    while n_real < budget:
        tick = time.perf_counter()
        query = optimizer.ask()
        decision += time.perf_counter() - tick
        if query.source == "real":
            value = problem.real(query.theta)
        elif query.source == "sim":
            if n_sim >= sim_cap:
                stop_reason = "max_sim_evaluations"
                break
            value = problem.sim(query.theta)
        else:  # pragma: no cover - refused above
            raise ValueError(f"unknown source {query.source!r}")
        tick = time.perf_counter()
        optimizer.tell(query, value)
        decision += time.perf_counter() - tick
        if query.source == "real":
            sims.append(n_sim)
            n_real += 1
            values.append(problem.score(optimizer.theta))
        else:
            n_sim += 1
    sims.append(n_sim)
    updates = getattr(optimizer, "updates", [])
    steps = step_outcomes(updates, problem.score)
    told = None
    if job["path"] == "told":
        told = {key: config.arguments()[key] for key in TOLD_KEYS if key in config.arguments()}
    prior = getattr(optimizer, "prior", None)
    return {
        "job": job,
        "label": job_label(job),
        "row": row_name(job),
        "config": optimizer.config(),
        "versions": installed_versions(),
        "true_lengthscales": problem.lengthscales.tolist(),
        "told": None if told is None else _plain(told),
        "values": values,
        "f_max": problem.f.max_drawn(),
        "f_max_definition": "largest latent f drawn in this run (robot and simulator queries, "
        "every theta*, both ends of every step): a lower bound of the path's maximum",
        "n_sim": sims,
        "n_real": n_real,
        "n_sim_total": n_sim,
        "stop_reason": stop_reason,
        "queries_per_update": [u.queries for u in updates],
        "sim_stops_per_update": [getattr(u, "stops", {}) for u in updates],
        "steps": steps,
        "two_point_returns": two_point_returns([u.theta for u in updates]),
        "points_drawn": {"f": len(problem.f), "gap": len(problem.gap)},
        "optimizer_seconds": decision,
        "generator_seconds": problem.f.seconds + problem.gap.seconds,
        "job_seconds": time.perf_counter() - start,
        **({"prior": prior.to_dict()} if prior is not None else {}),
    }


def _plain(value: Any) -> Any:
    from simtune.optimizers.base import jsonable

    return jsonable(value)


# ---------------------------------------------------------------------------------- report
def _order(record: Mapping[str, Any]) -> tuple[Any, ...]:
    job = record["job"]
    name = row_name(job)
    position = list(ROWS).index(name) if name in ROWS else len(ROWS)
    return (
        job["dim"],
        METHODS.index(job["method"]),
        job.get("commitment") or "",
        position,
        name,
    )


def calibration_rows(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per (label, d): runs, committed steps, fraction improving f, mean stated
    probability, improve − stated, and the steps taken uncommitted (at the query cap), in grid
    order (from :func:`simtune.experiments.calibration.calibration_table`)."""
    from simtune.experiments.calibration import calibration_table

    order: dict[tuple[str, int], tuple[Any, ...]] = {}
    for record in records:
        key = (record["label"], record["job"]["dim"])
        order[key] = min(order.get(key, _order(record)), _order(record))
    rows = []
    for row in calibration_table(list(records)):
        improve, stated = row["improve"], row["stated"]
        rows.append(
            {
                "method": row["method"],
                "d": row["d"],
                "runs": row["runs"],
                "updates/run": row["updates"],
                "committed": row["committed"],
                "improve f": improve,
                "mean stated": stated,
                "improve − stated": improve - stated,
                "uncommitted": row["uncommitted"],
                "uncommitted improve": row["uncommitted improve"],
            }
        )
    rows.sort(key=lambda row: order[(row["method"], row["d"])])
    return rows


def reliability_panels(
    records: Sequence[Mapping[str, Any]],
) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """Reliability bins per panel (method, d, commitment, family of rows, :data:`FAMILIES`),
    one line per row label, for :func:`simtune.plots.calibration.plot_reliability`."""
    from simtune.experiments.calibration import reliability

    grouped: dict[str, dict[str, list[Mapping[str, Any]]]] = {}
    for record in sorted(records, key=_order):
        job = record["job"]
        name = row_name(job)
        rule = f" {{{job['commitment']}}}" if job.get("commitment") else ""
        families = [family for family, names in FAMILIES.items() if name in names] or ["other"]
        for family in families:
            title = f"{job['method']}{rule} d={job['dim']}: {family}"
            grouped.setdefault(title, {}).setdefault(row_label(job), []).append(record)
    return {
        title: {label: reliability(list(runs)) for label, runs in lines.items()}
        for title, lines in grouped.items()
    }
