"""Hyperparameter uncertainty: a Laplace posterior over the scale of the stated kernel.

The model's hyperparameters, whether a user stated them or the simulator fit produced them,
are a belief and not the truth, and the HCI promise (docs/deviations.md H11) must hold under
that belief. The hyperparameters of the model are written as multiples of the stated ones,

    l = l₀ e^{z_l}         every lengthscale of f and of the gaps (one common factor)
    σ_f² = σ₀² e^{z_f}     the signal variance of f
    σ_n² = σ_n₀² e^{z_n}   the robot's noise variance (the target source)
    σ_g² = σ_g₀² e^{z_g}   the variance of the first gap with data (S-HCI-GIBO's reality gap)

with the hyperprior z ~ N(0, diag(w²)) (:class:`Hyperprior`; the stated values are its
median). The model's data update it: the posterior is approximated by the Laplace
approximation around the mode of

    log p(y | z) + log N(z; 0, diag(w²)),

where p(y | z) is the GP marginal likelihood. When the optimizer estimates the constant mean
(and the gaps' offsets) by generalized least squares, they are integrated out under a flat
prior instead (the restricted likelihood, which adds −½ log det HᵀA⁻¹H). One common lengthscale
factor, not d of them: the ≤ 5·d points of a local window cannot estimate d lengthscales, but
they do tell a kernel that is too smooth or too rough as a whole, which is what decides whether
a step of a given length is safe.

The improvement probability of a step is then the posterior average of the exact
probability over `samples` draws z_k of the Laplace posterior (antithetic pairs of fixed
standard normals):

    p̄ = (1/K) Σ_k Φ(m_k / √v_k),

with m_k and v_k the difference posterior of f(θ + s) − f(θ) under z_k (and, with an estimated
mean, the variance of the mean's estimate added: the universal-kriging term).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from simtune.models.gp import MultiSourceDerivativeGP
from simtune.models.kernels import DTYPE, SEKernel

#: The scale factors of the hyperposterior, in the order of `z`.
FACTORS = ("lengthscale", "outputscale", "noise", "gap")
#: Every setting of a :class:`Hyperprior`.
_SETTINGS = (*FACTORS, "samples", "ard", "fitted_noise", "fitted_ard")
#: Newton iterations of the mode search (each one a gradient and a Hessian by autograd).
_NEWTON_STEPS = 25
#: The mode and the draws stay within this many prior standard deviations of the centre.
_CLAMP = 4.0


@dataclass(frozen=True)
class Hyperprior:
    """Log-normal belief about how far the stated hyperparameters may be off.

    Each width is the standard deviation of the log of a factor: 0.35 puts the lengthscales
    within ×0.5–×2 of the stated ones with probability 0.95; 1.0 for the noise within ×0.14–×7.

    Attributes:
        lengthscale: width of the common lengthscale factor (f and the gaps).
        outputscale: width of the signal-variance factor.
        noise: width of the robot's noise-variance factor.
        gap: width of the gap-variance factor (models with a gap only).
        samples: draws of the posterior averaged by the commitment (an even number: antithetic
            pairs).
        ard: width of each lengthscale's own log factor around the common one (0: the stated
            ARD shape is trusted). With hyperparameters="simulator" the simulator fit's own
            uncertainty about each lengthscale (:func:`ard_uncertainty`) is added to it.
        fitted_noise: the noise width when the robot's noise is not stated but taken from the
            simulator fit (hyperparameters="simulator"): the simulator says little about the
            robot's noise, so the robot data decide it (×12 per width).
        fitted_ard: the least width of each lengthscale's own factor when the lengthscales
            are taken from the simulator fit, added in quadrature to the fit's Fisher interval
            (:func:`ard_uncertainty`). That interval is a local approximation and too narrow,
            with heavier tails than a normal: on the development objectives 0-11 of `bench
            calibration --misspecified` (d = 8, 96 fitted lengthscales) 8.3 % of the errors
            were beyond 1.96 Fisher widths; with 0.2 added 5.2 % (the 95 % intervals cover
            94.8 %, matching the commitment's α = 0.95). It also stands for the robot's shape
            differing from the simulator's.
    """

    lengthscale: float = 0.35
    outputscale: float = 0.7
    noise: float = 1.0
    gap: float = 1.0
    samples: int = 16
    ard: float = 0.0
    fitted_noise: float = 2.5
    fitted_ard: float = 0.2

    def __post_init__(self) -> None:
        for name in ("ard", "fitted_ard"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"hyperprior width {name} must be finite and >= 0, got {value!r}")
        for name in (*FACTORS, "fitted_noise"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(
                    f"hyperprior width {name} must be positive and finite, got {value!r}"
                )
        if not isinstance(self.samples, int) or self.samples < 2 or self.samples % 2:
            raise ValueError(
                f"hyperprior samples must be an even integer >= 2, got {self.samples!r}"
            )

    @property
    def widths(self) -> np.ndarray:
        """The widths w in the order of :data:`FACTORS`."""
        return np.array([getattr(self, name) for name in FACTORS], dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form."""
        return {
            name: getattr(self, name)
            for name in (*FACTORS, "samples", "ard", "fitted_noise", "fitted_ard")
        }

    @classmethod
    def create(cls, value: Hyperprior | dict[str, Any] | None) -> Hyperprior:
        """A hyperprior from itself, a mapping of its fields, or None (the defaults)."""
        if value is None:
            return cls()
        if isinstance(value, Hyperprior):
            return value
        if isinstance(value, dict):
            unknown = set(value) - set(_SETTINGS)
            if unknown:
                raise ValueError(f"unknown hyperprior settings {sorted(unknown)}")
            return cls(**value)
        raise TypeError(f"hyperprior must be a Hyperprior, a dict or None, got {value!r}")


def standard_normals(samples: int, seed: int, dim: int = 0) -> np.ndarray:
    """`samples x (4 + dim)` antithetic standard normals (rows k and k + samples/2 are
    negatives), from a generator of their own seeded with `seed` (the optimizer's stream is
    untouched): 4 for the factors, `dim` for each lengthscale's own deviation."""
    rng = np.random.default_rng([int(seed), 0x48595052])
    half = rng.standard_normal((samples // 2, 4 + int(dim)))
    return np.concatenate([half, -half])


def ard_uncertainty(
    X: Any,
    lengthscale: Any,
    outputscale: float,
    noise: float,
    *,
    width: float = 1.0,
    max_points: int = 300,
) -> np.ndarray:
    """Standard deviation of each log-lengthscale of an SE-ARD fit at the points `X`, `d`
    (the Fisher information of a Gaussian model does not depend on the observed values).

    The inverse Fisher information of (log l_1..d, log σ_f², log σ_n²) at the fitted values,
    I_ij = ½ tr(A⁻¹ ∂_i A A⁻¹ ∂_j A), with a N(0, width²) prior on each log factor (so a
    lengthscale the data do not determine gets sd ≈ `width`). A long lengthscale that the
    simulator barely varies along is weakly identified: this is how far it may be off. At most
    `max_points` evenly spaced rows of the data are used (fewer points: a wider, conservative
    interval).
    """
    X = np.asarray(X, dtype=np.float64)
    if X.shape[0] > max_points:
        X = X[np.linspace(0, X.shape[0] - 1, max_points).round().astype(int)]
    n, d = X.shape
    lengthscale = np.broadcast_to(np.asarray(lengthscale, dtype=np.float64), (d,))
    diff2 = ((X[:, None, :] - X[None, :, :]) / lengthscale) ** 2
    kernel = float(outputscale) * np.exp(-0.5 * diff2.sum(-1))
    cov = kernel + (float(noise) + 1e-10 * float(outputscale)) * np.eye(n)
    factor = np.linalg.cholesky(cov)

    def solve(matrix: np.ndarray) -> np.ndarray:
        return np.linalg.solve(factor.T, np.linalg.solve(factor, matrix))

    # ∂A/∂log l_j = K ∘ (x_j − x'_j)²/l_j², ∂A/∂log σ_f² = K, ∂A/∂log σ_n² = σ_n² I.
    derivatives = [solve(kernel * diff2[:, :, j]) for j in range(d)]
    derivatives += [solve(kernel), solve(float(noise) * np.eye(n))]
    size = d + 2
    information = np.zeros((size, size))
    for i in range(size):
        for j in range(i, size):
            value = 0.5 * float(np.sum(derivatives[i] * derivatives[j].T))
            information[i, j] = information[j, i] = value
    information += np.eye(size) / width**2
    covariance = np.linalg.inv(information)
    return np.sqrt(np.clip(np.diag(covariance)[:d], 0.0, width**2))


@dataclass
class HyperPosterior:
    """The Laplace posterior over the log factors z, and the models of its draws.

    Attributes:
        names: the factors that are free (a gap factor only when a gap has data).
        widths: their prior widths.
        mode: the posterior mode of z (`p`).
        covariance: the Laplace covariance of z (`p x p`).
        draws: the draws z_k (`K x p`).
        models: the model of each draw (mean and offsets by GLS when estimated).
        sources: the sources whose offsets are estimated (with the mean), or None when the
            mean is fixed.
        converged: whether the mode search met its tolerance.
        level_sd: the prior width of the levels in signal standard deviations (inf: flat).
        centre: the prior centre of the mean.
    """

    names: tuple[str, ...]
    widths: np.ndarray
    mode: np.ndarray
    covariance: np.ndarray
    draws: np.ndarray
    models: list[MultiSourceDerivativeGP]
    sources: tuple[int, ...] | None
    converged: bool
    mode_model: MultiSourceDerivativeGP = field(repr=False)
    level_sd: float = math.inf
    centre: float = 0.0

    def factor(self, name: str) -> float:
        """The posterior-mode factor on the stated value of `name` (1 when not free)."""
        return math.exp(float(self.mode[self.names.index(name)])) if name in self.names else 1.0

    def supported_factor(self, name: str, level: float = 1.96) -> float:
        """The factor closest to 1 (the stated value) that the posterior does not reject: 1
        inside the central interval mode ± `level` sd (in log units), else its nearer end."""
        if name not in self.names:
            return 1.0
        index = self.names.index(name)
        sd = math.sqrt(max(float(self.covariance[index, index]), 0.0))
        centre = float(self.mode[index])
        return math.exp(min(max(0.0, centre - level * sd), centre + level * sd))

    def summary(self) -> dict[str, dict[str, float]]:
        """Per free factor: the mode factor, its 95 % interval and the prior's."""
        out = {}
        for index, name in enumerate(self.names):
            sd = math.sqrt(max(float(self.covariance[index, index]), 0.0))
            centre = float(self.mode[index])
            out[name] = {
                "factor": math.exp(centre),
                "low": math.exp(centre - 1.96 * sd),
                "high": math.exp(centre + 1.96 * sd),
                "prior_sd": float(self.widths[index]),
                "z": centre / float(self.widths[index]),
            }
        return out

    def contradicted(self, level: float = 2.0) -> list[str]:
        """Factors whose mode lies more than `level` prior standard deviations from 1."""
        return [
            name
            for index, name in enumerate(self.names)
            if abs(float(self.mode[index])) > level * float(self.widths[index])
        ]

    def improvement_probabilities(self, start: Any, ends: Any) -> np.ndarray:
        """p̄ = mean over the draws of Φ(m_k/√v_k) for f(end_j) − f(start), per row of `ends`."""
        total = None
        for model in self.models:
            mean, variance = _difference(model, start, ends, self.sources, self.level_sd)
            p = _normal_cdf(mean, variance)
            total = p if total is None else total + p
        assert total is not None
        return total / len(self.models)


def _normal_cdf(mean: np.ndarray, variance: np.ndarray) -> np.ndarray:
    from simtune.hci import exact_improvement_probability

    return exact_improvement_probability(mean, variance)


def _difference(
    model: MultiSourceDerivativeGP,
    start: Any,
    ends: Any,
    sources: tuple[int, ...] | None,
    level_sd: float = math.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Difference posterior; with an estimated mean, plus the variance of its estimate."""
    posterior = model.difference_posterior(start, ends)
    mean = posterior.mean.numpy()
    variance = posterior.variance.numpy()
    if sources is None or model.n == 0:
        return mean, variance
    start_t = torch.as_tensor(np.asarray(start, dtype=np.float64)).reshape(1, -1)
    ends_t = torch.as_tensor(np.asarray(ends, dtype=np.float64)).reshape(-1, model.dim)
    target = torch.full((1,), model.target, dtype=torch.long)
    targets = torch.full((ends_t.shape[0],), model.target, dtype=torch.long)
    diff = model.covariance(model.train_X, model.train_source, ends_t, targets) - model.covariance(
        model.train_X, model.train_source, start_t, target
    )
    basis = model.mean_basis(sources)
    factor = model.cholesky_factor
    whitened_basis = torch.linalg.solve_triangular(factor, basis, upper=False)
    whitened_diff = torch.linalg.solve_triangular(factor, diff, upper=False)
    # The basis of f(end) − f(start) is 0 (a constant cancels), so the universal-kriging term
    # is uᵀ (HᵀA⁻¹H + P)⁻¹ u with u = HᵀA⁻¹ (c_end − c_start) and P the levels' prior precision.
    u = whitened_basis.T @ whitened_diff
    gram = whitened_basis.T @ whitened_basis + torch.diag(model.level_precisions(sources, level_sd))
    extra = (u * torch.linalg.solve(gram, u)).sum(0)
    return mean, variance + extra.clamp_min(0.0).numpy()


def _free_factors(model: MultiSourceDerivativeGP, gap_source: int | None) -> tuple[str, ...]:
    names = ["lengthscale", "outputscale", "noise"]
    if gap_source is not None and gap_source in model.gaps:
        has_data = bool((model.train_source == gap_source).any()) or gap_source == model.target
        if has_data:
            names.append("gap")
    return tuple(names)


def _sq_distances(x: Tensor, lengthscale: Tensor) -> Tensor:
    scaled = x / lengthscale
    sq = (scaled * scaled).sum(1)
    return (sq[:, None] + sq[None, :] - 2.0 * scaled @ scaled.T).clamp_min(0.0)


class _Evidence:
    """Negative log posterior of the log factors z for one model's data (torch, autograd)."""

    def __init__(
        self,
        model: MultiSourceDerivativeGP,
        names: tuple[str, ...],
        widths: np.ndarray,
        gap_source: int | None,
        sources: tuple[int, ...] | None,
        level_sd: float = math.inf,
        centre: float = 0.0,
    ) -> None:
        self.model = model
        self.level_sd = float(level_sd)
        self.names = names
        self.widths = torch.as_tensor(widths, dtype=DTYPE)
        self.gap_source = gap_source
        x, s = model.train_X, model.train_source
        self.y = model.train_Y.reshape(-1, 1)
        kernel = model.kernel
        self.f_distances = _sq_distances(x, kernel.lengthscale)
        self.f_scale = kernel.outputscale
        self.gaps = []
        for source, gap in model.gaps.items():
            mask = (s == source).to(DTYPE)
            self.gaps.append(
                (
                    source,
                    gap.outputscale,
                    mask[:, None] * mask[None, :],
                    _sq_distances(x, gap.lengthscale),
                )
            )
        self.target_rows = (s == model.target).to(DTYPE)
        self.noise = model.noise[s]
        if sources is None:
            self.basis = None
            self.offset_y = self.y - model._prior_means().reshape(-1, 1)
        else:
            self.basis = model.mean_basis(sources)
            present = model.estimable_offsets(sources)
            centres = torch.zeros(1 + len(present), dtype=DTYPE)
            centres[0] = float(centre)
            self.centred_y = self.y - self.basis @ centres.reshape(-1, 1)
            # Prior variances of the levels / level_sd², and whether each scales with z_f or z_g.
            self.level_scales = [(model.kernel.outputscale, "outputscale")]
            for k in present:
                level_gap = model.gaps.get(k)
                if level_gap is None:
                    self.level_scales.append((model.kernel.outputscale, "outputscale"))
                else:
                    self.level_scales.append(
                        (level_gap.outputscale, "gap" if k == gap_source else "")
                    )
        self.n = x.shape[0]
        self.scale = max(self.f_scale, 1e-12)

    def _part(self, z: Tensor, name: str) -> Tensor:
        return z[self.names.index(name)] if name in self.names else torch.zeros((), dtype=DTYPE)

    def covariance(self, z: Tensor) -> Tensor:
        length = torch.exp(-2.0 * self._part(z, "lengthscale"))  # 1/factor² on the distances
        cov = (
            self.f_scale
            * torch.exp(self._part(z, "outputscale"))
            * torch.exp(-0.5 * self.f_distances * length)
        )
        for source, scale, mask, distances in self.gaps:
            factor = torch.exp(self._part(z, "gap")) if source == self.gap_source else 1.0
            cov = cov + mask * (scale * factor) * torch.exp(-0.5 * distances * length)
        noise_factor = torch.exp(self._part(z, "noise"))
        noise = self.noise * (1.0 + self.target_rows * (noise_factor - 1.0))
        jitter = 1e-10 * self.scale
        return cov + torch.diag(noise + jitter)

    def __call__(self, z: Tensor) -> Tensor:
        factor = torch.linalg.cholesky(self.covariance(z))
        logdet = 2.0 * torch.log(torch.diagonal(factor)).sum()
        if self.basis is None:
            residual = torch.linalg.solve_triangular(factor, self.offset_y, upper=False)
            fit = (residual * residual).sum()
            extra = torch.zeros((), dtype=DTYPE)
        else:
            # Levels β ~ N(c, P⁻¹) integrated out (P = 0: the restricted likelihood):
            # (y−Hc)ᵀ(A + HP⁻¹Hᵀ)⁻¹(y−Hc) = |w|² − bᵀ(G + P)⁻¹b with w = L⁻¹(y − Hc), b = L⁻¹Hᵀ w,
            # log det(A + HP⁻¹Hᵀ) = log det A + log det(G + P) − log det P.
            wb = torch.linalg.solve_triangular(factor, self.basis, upper=False)
            wy = torch.linalg.solve_triangular(factor, self.centred_y, upper=False)
            if math.isinf(self.level_sd):
                precision = torch.zeros(len(self.level_scales), dtype=DTYPE)
                log_variances = torch.zeros((), dtype=DTYPE)
            else:
                variances = torch.stack(
                    [
                        self.level_sd**2 * scale * torch.exp(self._part(z, name))
                        if name
                        else torch.as_tensor(self.level_sd**2 * scale, dtype=DTYPE)
                        for scale, name in self.level_scales
                    ]
                )
                precision = 1.0 / variances
                log_variances = torch.log(variances).sum()
            gram = wb.T @ wb + torch.diag(precision)
            b = wb.T @ wy
            fit = (wy * wy).sum() - (b * torch.linalg.solve(gram, b)).sum()
            extra = torch.logdet(gram) + log_variances
        prior = ((z / self.widths) ** 2).sum()
        return 0.5 * (fit + logdet + extra + prior)


def fit_hyperposterior(
    model: MultiSourceDerivativeGP,
    prior: Hyperprior,
    normals: np.ndarray,
    *,
    gap_source: int | None = None,
    sources: Sequence[int] | None = None,
    level_sd: float = math.inf,
    centre: float = 0.0,
    ard_sd: Any = None,
) -> HyperPosterior:
    """The Laplace posterior of the log factors z given `model`'s data, and its draws' models.

    Args:
        model: the model with the stated hyperparameters (the prior's centre) and the data.
        prior: the hyperprior widths and the number of draws.
        normals: `samples x 4` standard normals (:func:`standard_normals`).
        gap_source: the source whose gap variance is a free factor (None: no gap factor).
        sources: estimate the mean and these sources' offsets (None: the model's mean and
            offsets are fixed).
        level_sd: prior width of the mean (and offsets) in units of σ_f (σ_g): the levels
            ~ N(centre, (level_sd·σ)²), integrated out; inf: a flat prior (GLS).
        centre: prior centre of the mean.
        ard_sd: `d` widths of each lengthscale's own log factor around the common one (None:
            0); the draws then use `normals[:, 4:]` (`samples x (4 + d)`). The robot data
            update only the common factor; the per-lengthscale deviations keep their prior.
    """
    names = _free_factors(model, gap_source)
    index = [FACTORS.index(name) for name in names]
    widths = prior.widths[index]
    estimate = None if sources is None else tuple(int(k) for k in sources)
    if model.n == 0:
        mode = np.zeros(len(names))
        covariance = np.diag(widths**2)
        converged = True
    else:
        evidence = _Evidence(model, names, widths, gap_source, estimate, level_sd, centre)
        mode, covariance, converged = _laplace(evidence, widths)
    chol = np.linalg.cholesky(covariance + 1e-12 * np.eye(len(names)))
    draws = mode[None, :] + normals[:, index] @ chol.T
    bound = _CLAMP * widths
    draws = np.clip(draws, -bound, bound)
    levels = (level_sd, centre)
    if ard_sd is None or not np.any(np.asarray(ard_sd) > 0):
        deviations = [None] * draws.shape[0]
    else:
        ard = np.broadcast_to(np.asarray(ard_sd, dtype=np.float64), (model.dim,))
        if normals.shape[1] < 4 + model.dim:
            raise ValueError(
                f"ard_sd needs {4 + model.dim} normals per draw, got {normals.shape[1]}"
            )
        deviations = list(np.clip(normals[:, 4 : 4 + model.dim] * ard, -_CLAMP * ard, _CLAMP * ard))
    models = [
        _scaled_model(model, names, z, gap_source, estimate, levels, deviation)
        for z, deviation in zip(draws, deviations, strict=True)
    ]
    return HyperPosterior(
        names=names,
        widths=widths,
        mode=mode,
        covariance=covariance,
        draws=draws,
        models=models,
        sources=estimate,
        converged=converged,
        mode_model=_scaled_model(model, names, mode, gap_source, estimate, levels),
        level_sd=float(level_sd),
        centre=float(centre),
    )


def _laplace(evidence: _Evidence, widths: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Damped Newton from z = 0 to the mode (within ±_CLAMP·w), then the inverse Hessian.

    Data the likelihood cannot evaluate finitely (values of extreme magnitude against the
    stated scale) leave the prior: mode 0 and covariance diag(w²), not converged."""
    prior = (np.zeros(len(widths)), np.diag(widths**2), False)
    try:
        mode, covariance, converged = _newton(evidence, widths)
    except (torch.linalg.LinAlgError, RuntimeError, ValueError):
        return prior
    if not (np.all(np.isfinite(mode)) and np.all(np.isfinite(covariance))):
        return prior
    return mode, covariance, converged


def _newton(evidence: _Evidence, widths: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    p = len(widths)
    bound = torch.as_tensor(_CLAMP * widths, dtype=DTYPE)
    z = torch.zeros(p, dtype=DTYPE)
    value = evidence(z)
    converged = False
    precision_floor = 1.0 / float(np.max(widths) ** 2)
    for _ in range(_NEWTON_STEPS):
        z_req = z.clone().requires_grad_(True)
        grad = torch.autograd.grad(evidence(z_req), z_req)[0]
        hessian = torch.autograd.functional.hessian(evidence, z)
        if not (bool(torch.all(torch.isfinite(grad))) and bool(torch.all(torch.isfinite(hessian)))):
            break
        eigenvalues, vectors = torch.linalg.eigh(0.5 * (hessian + hessian.T))
        eigenvalues = eigenvalues.clamp_min(precision_floor)
        step = -(vectors @ ((vectors.T @ grad) / eigenvalues))
        if float((grad * step).sum().abs()) < 1e-10:
            converged = True
            break
        t = 1.0
        while True:
            candidate = torch.maximum(torch.minimum(z + t * step, bound), -bound)
            try:
                new_value = evidence(candidate)
            except torch.linalg.LinAlgError:
                new_value = torch.tensor(math.inf, dtype=DTYPE)
            if not bool(torch.isfinite(new_value)):
                new_value = torch.tensor(math.inf, dtype=DTYPE)
            if bool(new_value <= value) or t < 1e-4:
                break
            t *= 0.5
        if not bool(new_value <= value):
            converged = True  # no descent direction left within the bounds
            break
        z, value = candidate, new_value
    hessian = torch.autograd.functional.hessian(evidence, z)
    eigenvalues, vectors = torch.linalg.eigh(0.5 * (hessian + hessian.T))
    eigenvalues = eigenvalues.clamp_min(precision_floor)
    covariance = (vectors / eigenvalues) @ vectors.T
    return z.detach().numpy().copy(), covariance.detach().numpy().copy(), converged


def _scaled_model(
    model: MultiSourceDerivativeGP,
    names: tuple[str, ...],
    z: np.ndarray,
    gap_source: int | None,
    sources: tuple[int, ...] | None,
    levels: tuple[float, float] = (math.inf, 0.0),
    deviation: np.ndarray | None = None,
) -> MultiSourceDerivativeGP:
    """`model` with the hyperparameters of the log factors `z` (mean and offsets estimated
    under the levels' prior `levels` = (level_sd, centre) when `sources` is given)."""
    factors = {name: math.exp(float(value)) for name, value in zip(names, z, strict=True)}
    length: Any = factors.get("lengthscale", 1.0)
    if deviation is not None:
        length = torch.as_tensor(length * np.exp(deviation), dtype=DTYPE)
    kernel = SEKernel(
        model.kernel.lengthscale * length,
        model.kernel.outputscale * factors.get("outputscale", 1.0),
    )
    gaps = {
        source: SEKernel(
            gap.lengthscale * length,
            gap.outputscale * (factors.get("gap", 1.0) if source == gap_source else 1.0),
        )
        for source, gap in model.gaps.items()
    }
    noise = model.noise.clone()
    noise[model.target] = noise[model.target] * factors.get("noise", 1.0)
    scaled = model.rebuild(kernel=kernel, gaps=gaps, noise=noise)
    if sources is not None and scaled.n:
        mean, offsets = scaled.gls_mean(
            [k for k in sources if k != model.target], levels[0], levels[1]
        )
        scaled = scaled.with_mean(mean, offsets)
    return scaled


def pair_posterior(
    X: Any,
    residuals: Any,
    lengthscale: Any,
    gap_outputscale: float,
    noise: float,
    *,
    gap_width: float = 1.0,
    noise_width: float = 2.5,
) -> HyperPosterior:
    """The Laplace posterior of the reality gap from real − sim pairs at the same θ.

    The residuals r(θ) = real(θ) − sim(θ) are modelled as c + g(θ) + ε, with an unknown
    constant c (the robot's offset from the simulator; a flat prior, integrated out), g a GP
    with the stated lengthscales (fixed) and variance σ_g² = `gap_outputscale` · e^{z_g}, and
    ε of variance `noise` · e^{z_n} (the robot's noise plus the simulator's). Its factors are
    "outputscale" (the gap variance) and "noise"; an offset or white noise between robot and
    simulator moves c and the noise, not the gap, and a few pairs cannot push the noise far
    below what they show: the hyperprior (widths `gap_width`, `noise_width`) bounds the move.
    """
    X = np.asarray(X, dtype=np.float64)
    r = np.asarray(residuals, dtype=np.float64).reshape(-1)
    kernel = SEKernel.create(lengthscale, gap_outputscale, X.shape[1])
    model = MultiSourceDerivativeGP(X, r, kernel=kernel, noise=noise, n_sources=1)
    prior = Hyperprior(lengthscale=1e-6, outputscale=gap_width, noise=noise_width, samples=2)
    return fit_hyperposterior(model, prior, standard_normals(2, 0), sources=())
