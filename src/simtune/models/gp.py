"""Derivative GP: closed-form posterior of ∇f at a point from zeroth-order observations.

Notation (paper eq. posterior_derivative, multi-source kernel eq. new_kernel):
    observations y_i = f_{s_i}(x_i) + ε_i,  ε_i ~ N(0, σ²_{s_i}),  s_i ∈ {0 = real, 1, 2, … = sims}
    f_s = f + g_s, f ~ GP(m, K_f), g_s ~ GP(0, K_s) independent (a "gap" kernel for some sources)
    k((x, s), (x', s')) = K_f(x, x') + [s = s' ∈ gaps] K_s(x, x')
    A = k(X, X) + diag(σ²_s) = L Lᵀ,  α = A⁻¹ (y − m)
    target t (default 0): the source whose gradient is inferred; G = Cov[∇f_t(θ), y] (`d x n`)
    μ' = G α,  Σ' = Cov[∇f_t(θ)] − G A⁻¹ Gᵀ,  Cov[∇f_t(θ)] = σ_f² Λ_f⁻¹ (+ σ_t² Λ_t⁻¹ if t ∈ gaps)

With one source and no gaps this is the single-source model of GIBO (paper eq. model_GIBO).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple, Self

import numpy as np
import torch
from torch import Tensor

from simtune.errors import ShapeError
from simtune.models.kernels import DTYPE, SEKernel, as_float64
from simtune.models.linalg import delete_from_cholesky, extend_cholesky, robust_cholesky


class GradientPosterior(NamedTuple):
    """Gaussian belief N(mean, covariance) over ∇f at one point (`d` and `d x d`)."""

    mean: Tensor
    covariance: Tensor


class FunctionPosterior(NamedTuple):
    """Marginal Gaussian beliefs over f at a batch of points (`m` means and variances)."""

    mean: Tensor
    variance: Tensor


def _check_points(x: Any, dim: int | None, name: str) -> Tensor:
    x = as_float64(x)
    if x.ndim == 1 and dim is not None and x.numel() == dim:
        x = x.reshape(1, dim)
    if x.ndim != 2 or (dim is not None and x.shape[1] != dim):
        expected = f"n x {dim}" if dim is not None else "n x d"
        raise ShapeError(f"{name} must have shape {expected}, got {tuple(x.shape)}")
    if not bool(torch.all(torch.isfinite(x))):
        raise ValueError(f"{name} contains non-finite entries: {x}")
    return x


def _check_values(y: Any, count: int, name: str) -> Tensor:
    """`y` as a float64 vector of `count` finite values (the targets of `count` inputs)."""
    y = as_float64(y).reshape(-1)
    if y.numel() != count:
        raise ShapeError(f"{name} has {y.numel()} values for {count} inputs")
    if not bool(torch.all(torch.isfinite(y))):
        raise ValueError(f"{name} contains non-finite values: {y.tolist()}")
    return y


class MultiSourceDerivativeGP:
    """Exact float64 GP over (θ, source) with gradient posteriors for the target source.

    Args:
        train_X: `n x d` observed inputs.
        train_Y: `n` observed values.
        train_source: `n` source indices (0 = real); defaults to all `target`.
        kernel: K_f, shared by all sources.
        noise: noise variance per source, `S` values (a scalar means one value for all sources).
        gaps: source index → gap kernel K_s added on pairs where both points come from source s.
        mean: constant prior mean m of f.
        offsets: source index → constant added to the prior mean of that source (the gap's
            mean: f_s = f + g_s with E[g_s] = offset); none by default (zero-mean gaps).
        target: source whose function/gradient the posteriors describe.
        n_sources: number of sources S (inferred from `noise`, `gaps` and the data if omitted).
    """

    def __init__(
        self,
        train_X: Any,
        train_Y: Any,
        train_source: Any = None,
        *,
        kernel: SEKernel,
        noise: float | Any,
        gaps: Mapping[int, SEKernel] | None = None,
        mean: float = 0.0,
        offsets: Mapping[int, float] | None = None,
        target: int = 0,
        n_sources: int | None = None,
    ) -> None:
        self.kernel = kernel
        self.target = int(target)
        self.offsets: dict[int, float] = {
            int(k): float(v) for k, v in (offsets or {}).items() if float(v) != 0.0
        }
        if not all(math.isfinite(v) for v in self.offsets.values()):
            raise ValueError(f"offsets must be finite, got {self.offsets}")
        if self.target in self.offsets:
            raise ValueError("the target source has no offset (its level is `mean`)")
        self.gaps: dict[int, SEKernel] = dict(gaps or {})
        self.mean = float(mean)
        self.target = int(target)
        x = _check_points(train_X, kernel.dim, "train_X") if _size(train_X) else _empty(kernel.dim)
        y = _check_values(train_Y, x.shape[0], "train_Y")
        if train_source is None:
            s = torch.full((x.shape[0],), self.target, dtype=torch.long)
        else:
            s = torch.as_tensor(train_source, dtype=torch.long).reshape(-1)
            if s.numel() != x.shape[0]:
                raise ShapeError(f"train_source has {s.numel()} entries for {x.shape[0]} inputs")
        noise_t = as_float64(noise).reshape(-1)
        needed = (
            max(
                [self.target, *self.gaps.keys(), *self.offsets.keys(), *(s.tolist() or [0])],
                default=0,
            )
            + 1
        )
        count = n_sources if n_sources is not None else max(needed, noise_t.numel())
        if noise_t.numel() == 1:
            noise_t = noise_t.expand(count).clone()
        if noise_t.numel() != count or count < needed:
            raise ValueError(f"noise must give one variance per source ({count}), got {noise_t}")
        if bool(torch.any(noise_t <= 0)) or not bool(torch.all(torch.isfinite(noise_t))):
            raise ValueError(f"noise variances must be positive and finite, got {noise_t.tolist()}")
        if bool(torch.any((s < 0) | (s >= count))):
            raise ValueError(f"source index out of range [0, {count}): {s.tolist()}")
        for source, gap in self.gaps.items():
            if gap.dim != kernel.dim:
                raise ShapeError(f"gap kernel of source {source} has dimension {gap.dim}")
        self.noise = noise_t
        self.train_X, self.train_Y, self.train_source = x, y, s
        self._factor = (
            robust_cholesky(self._observation_covariance(x, s))
            if x.shape[0]
            else (torch.zeros(0, 0, dtype=DTYPE))
        )
        self._alpha = self._solve_alpha()

    # ------------------------------------------------------------------ snapshots
    #: Every attribute of a model; `to_state` refuses a model with others (a new attribute
    #: must be added to the snapshot, or a restored model would silently lack it).
    _STATE_FIELDS = frozenset(
        (
            "kernel",
            "gaps",
            "mean",
            "target",
            "noise",
            "train_X",
            "train_Y",
            "train_source",
            "_factor",
            "_alpha",
            "offsets",
        )
    )

    def to_state(self) -> dict[str, Any]:
        """The exact model as plain data (numpy arrays, numbers), Cholesky factor included.

        The factor is the one built incrementally by `condition`/`remove`; refactorizing the
        data would differ from it in the last bits, so it is stored as is.
        """
        unknown = set(self.__dict__) - self._STATE_FIELDS
        if unknown:
            raise TypeError(f"{type(self).__name__} has attributes no snapshot keeps: {unknown}")
        state = {
            "class": type(self).__name__,
            "kernel": _kernel_state(self.kernel),
            "gaps": [[int(k), _kernel_state(v)] for k, v in self.gaps.items()],
            "mean": self.mean,
            "target": self.target,
            "noise": self.noise.numpy().copy(),
            "train_X": self.train_X.numpy().copy(),
            "train_Y": self.train_Y.numpy().copy(),
            "train_source": self.train_source.numpy().copy(),
            "factor": self._factor.numpy().copy(),
            "alpha": self._alpha.numpy().copy(),
            # The memory layout of the matrices: LAPACK returns the factor column-major, and
            # later products round differently on another layout.
            "layout": {name: _layout(getattr(self, name)) for name in ("train_X", "_factor")},
        }
        if self.offsets:  # absent when there are none, as in states written before offsets
            state["offsets"] = [[k, v] for k, v in sorted(self.offsets.items())]
        return state

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> MultiSourceDerivativeGP:
        """Inverse of :meth:`to_state` (shapes and types checked; ValueError when they fail)."""
        classes = {c.__name__: c for c in (MultiSourceDerivativeGP, DerivativeGP)}
        model_cls = classes.get(state["class"])
        if model_cls is None or not issubclass(model_cls, cls):
            raise ValueError(f"not a {cls.__name__} state: class {state['class']!r}")
        kernel = _kernel_from_state(state["kernel"])
        d = kernel.dim
        layout = state["layout"]
        x = _tensor(state["train_X"], np.float64, "train_X", layout["train_X"])
        n = x.shape[0] if x.ndim == 2 else -1
        y = _tensor(state["train_Y"], np.float64, "train_Y")
        s = _tensor(state["train_source"], np.int64, "train_source")
        factor = _tensor(state["factor"], np.float64, "factor", layout["_factor"])
        alpha = _tensor(state["alpha"], np.float64, "alpha")
        noise = _tensor(state["noise"], np.float64, "noise")
        if (
            x.shape != (n, d)
            or y.shape != (n,)
            or s.shape != (n,)
            or factor.shape != (n, n)
            or alpha.shape != (n,)
            or noise.ndim != 1
        ):
            raise ValueError(f"model state has inconsistent shapes for {n} points in {d}-d")
        if n and (int(s.min()) < 0 or int(s.max()) >= noise.numel()):
            raise ValueError("model state has a source index out of range")
        model = object.__new__(model_cls)
        model.__dict__.update(
            kernel=kernel,
            gaps={int(k): _kernel_from_state(v) for k, v in state["gaps"]},
            mean=float(state["mean"]),
            target=int(state["target"]),
            noise=noise,
            train_X=x,
            train_Y=y,
            train_source=s,
            _factor=factor,
            _alpha=alpha,
            offsets={int(k): float(v) for k, v in state.get("offsets", [])},
        )
        if any(not 0 <= k < noise.numel() for k in model.offsets):
            raise ValueError("model state has an offset for a source out of range")
        return model

    # ------------------------------------------------------------------ construction helpers
    def with_mean(self, mean: float, offsets: Mapping[int, float] | None = None) -> Self:
        """The same model with constant prior mean `mean` (and, if given, these per-source
        offsets; otherwise the current ones), same data and factor."""
        if not math.isfinite(mean):
            raise ValueError(f"mean must be finite, got {mean!r}")
        clone = object.__new__(type(self))
        clone.__dict__.update(self.__dict__)
        clone.mean = float(mean)
        if offsets is not None:
            clone.offsets = {int(k): float(v) for k, v in offsets.items() if float(v) != 0.0}
            if any(not 0 <= k < self.n_sources or k == self.target for k in clone.offsets):
                raise ValueError(f"offset for a source out of range: {sorted(clone.offsets)}")
        clone._alpha = clone._solve_alpha()
        return clone

    def rebuild(self, **changes: Any) -> MultiSourceDerivativeGP:
        """A model on the same data with some of kernel, noise, gaps, mean, offsets changed
        (refactorized)."""
        unknown = set(changes) - {"kernel", "noise", "gaps", "mean", "offsets"}
        if unknown:
            raise TypeError(f"rebuild() got unexpected settings {sorted(unknown)}")
        settings: dict[str, Any] = {
            "kernel": self.kernel,
            "noise": self.noise,
            "gaps": self.gaps,
            "mean": self.mean,
            "offsets": self.offsets,
        }
        settings.update(changes)
        return MultiSourceDerivativeGP(
            self.train_X,
            self.train_Y,
            self.train_source,
            target=self.target,
            n_sources=self.n_sources,
            **settings,
        )

    def estimable_offsets(self, sources: Sequence[int]) -> list[int]:
        """The sources of `sources` whose offset the data identify: those with data, and only
        when the target has data too (else the mean and an offset are confounded)."""
        if self.target in sources:
            raise ValueError("the target source has no offset (its level is the mean)")
        if not bool((self.train_source == self.target).any()):
            return []
        return [int(k) for k in sources if bool((self.train_source == int(k)).any())]

    def mean_basis(self, sources: Sequence[int] = ()) -> Tensor:
        """`n x (1 + m)` basis of the constant mean and of the offsets the data identify
        (:meth:`estimable_offsets`)."""
        columns = [torch.ones(self.n, dtype=DTYPE)]
        columns += [(self.train_source == k).to(DTYPE) for k in self.estimable_offsets(sources)]
        return torch.stack(columns, dim=1)

    def level_precisions(self, sources: Sequence[int], level_sd: float) -> Tensor:
        """Prior precisions of the mean and of each estimable offset of `sources`: the mean
        ~ N(centre, (level_sd·σ_f)²) and each offset ~ N(0, (level_sd·σ_g)²), σ_g² that
        source's gap variance (σ_f² without a gap); 0 (a flat prior) for level_sd = inf."""
        present = self.estimable_offsets(sources)
        if not level_sd > 0:
            raise ValueError(f"level_sd must be positive (inf: flat), got {level_sd}")
        if math.isinf(level_sd):
            return torch.zeros(1 + len(present), dtype=DTYPE)
        variances = [self.kernel.outputscale] + [
            self.gaps[k].outputscale if k in self.gaps else self.kernel.outputscale for k in present
        ]
        return 1.0 / (level_sd**2 * torch.as_tensor(variances, dtype=DTYPE))

    def gls_mean(
        self, sources: Sequence[int] = (), level_sd: float = math.inf, centre: float = 0.0
    ) -> tuple[float, dict[int, float]]:
        """Estimate of the constant mean (and the offsets of `sources`) under this model's
        covariance A: the posterior mean β = (HᵀA⁻¹H + P)⁻¹ (HᵀA⁻¹y + P c) of the levels
        under the prior of :meth:`level_precisions` (centre c: `centre` for the mean, 0 for the
        offsets); with level_sd = inf (P = 0) the generalized-least-squares estimate
        (HᵀA⁻¹H)⁻¹ HᵀA⁻¹y.

        Offsets the data do not identify are 0 (:meth:`estimable_offsets`). With no data the
        current mean and offsets are returned.
        """
        if self.n == 0:
            return self.mean, dict(self.offsets)
        present = self.estimable_offsets(sources)
        basis = self.mean_basis(sources)
        precision = self.level_precisions(sources, level_sd)
        centres = torch.zeros(len(present) + 1, dtype=DTYPE)
        centres[0] = float(centre)
        whitened_basis = torch.linalg.solve_triangular(self._factor, basis, upper=False)
        whitened_y = torch.linalg.solve_triangular(
            self._factor, self.train_Y.reshape(-1, 1), upper=False
        )
        gram = whitened_basis.T @ whitened_basis + torch.diag(precision)
        right = whitened_basis.T @ whitened_y + (precision * centres).reshape(-1, 1)
        beta = torch.linalg.solve(gram, right).reshape(-1)
        offsets = {k: float(b) for k, b in zip(present, beta[1:].tolist(), strict=True)}
        return float(beta[0]), offsets

    def _replace_data(self, x: Tensor, y: Tensor, s: Tensor, factor: Tensor) -> Self:
        clone = object.__new__(type(self))
        clone.__dict__.update(self.__dict__)
        clone.train_X, clone.train_Y, clone.train_source, clone._factor = x, y, s, factor
        clone._alpha = clone._solve_alpha()
        return clone

    def _prior_means(self) -> Tensor:
        """Prior mean of each observation: the mean plus its source's offset."""
        means = torch.full((self.n,), self.mean, dtype=DTYPE)
        for source, offset in self.offsets.items():
            means = means + offset * (self.train_source == source).to(DTYPE)
        return means

    def _solve_alpha(self) -> Tensor:
        if self.n == 0:
            return torch.zeros(0, dtype=DTYPE)
        centred = (self.train_Y - self._prior_means()).reshape(-1, 1)
        return torch.cholesky_solve(centred, self._factor).reshape(-1)

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        """Number of observations."""
        return self.train_X.shape[0]

    @property
    def dim(self) -> int:
        """Input dimension d."""
        return self.kernel.dim

    @property
    def n_sources(self) -> int:
        """Number of information sources S."""
        return self.noise.numel()

    @property
    def cholesky_factor(self) -> Tensor:
        """Lower factor L of k(X, X) + diag(σ²), `n x n`."""
        return self._factor

    # ------------------------------------------------------------------ covariances
    def covariance(self, x1: Tensor, s1: Tensor, x2: Tensor, s2: Tensor) -> Tensor:
        """Noise-free k((x1, s1), (x2, s2)), `n1 x n2`."""
        cov = self.kernel(x1, x2)
        for source, gap in self.gaps.items():
            mask = (s1 == source).to(DTYPE)[:, None] * (s2 == source).to(DTYPE)[None, :]
            if bool(mask.any()):
                cov = cov + mask * gap(x1, x2)
        return cov

    def prior_variance(self, source: int) -> float:
        """Prior variance of f_source at any point (without noise)."""
        gap = self.gaps.get(source)
        return self.kernel.outputscale + (gap.outputscale if gap is not None else 0.0)

    def _observation_covariance(self, x: Tensor, s: Tensor) -> Tensor:
        cov = self.covariance(x, s, x, s)
        return cov + torch.diag(self.noise[s])

    def gradient_cross_covariance(self, theta: Tensor, x: Tensor, s: Tensor) -> Tensor:
        """Cov[∇f_target(θ), f_s(x)] for each row, `n x d` (only the gaps of `target` enter)."""
        cross = self.kernel.gradient(theta, x)
        gap = self.gaps.get(self.target)
        if gap is not None:
            own = (s == self.target).to(DTYPE)[:, None]
            if bool(own.any()):
                cross = cross + own * gap.gradient(theta, x)
        return cross

    def gradient_prior_covariance(self) -> Tensor:
        """Cov[∇f_target(θ)] before any data, `d x d`."""
        cov = self.kernel.gradient_covariance()
        gap = self.gaps.get(self.target)
        return cov + gap.gradient_covariance() if gap is not None else cov

    # ------------------------------------------------------------------ posteriors
    def _whitened_gradient(self, theta: Tensor) -> Tensor:
        """W = L⁻¹ Gᵀ (`n x d`), so that G A⁻¹ Gᵀ = WᵀW."""
        cross = self.gradient_cross_covariance(theta, self.train_X, self.train_source)
        return torch.linalg.solve_triangular(self._factor, cross, upper=False)

    def gradient_posterior(self, theta: Any) -> GradientPosterior:
        """Posterior N(μ', Σ') of ∇f_target at `theta` (`d`), paper eq. posterior_derivative.

        μ' = G A⁻¹ (y − m) and Σ' = σ_f² Λ⁻¹ − G A⁻¹ Gᵀ; the constant prior mean has zero gradient.
        """
        theta = self._check_theta(theta)
        prior = self.gradient_prior_covariance()
        if self.n == 0:
            return GradientPosterior(torch.zeros(self.dim, dtype=DTYPE), prior)
        cross = self.gradient_cross_covariance(theta, self.train_X, self.train_source)
        whitened = torch.linalg.solve_triangular(self._factor, cross, upper=False)
        cov = prior - whitened.T @ whitened
        return GradientPosterior(cross.T @ self._alpha, 0.5 * (cov + cov.T))

    def posterior(self, x: Any, source: int | None = None) -> FunctionPosterior:
        """Posterior mean and variance of f_source (default: the target) at the rows of `x`."""
        x = _check_points(x, self.dim, "x")
        source = self._check_source(source)
        s = torch.full((x.shape[0],), source, dtype=torch.long)
        prior_var = torch.full((x.shape[0],), self.prior_variance(source), dtype=DTYPE)
        level = self.mean + self.offsets.get(source, 0.0)
        if self.n == 0:
            return FunctionPosterior(torch.full_like(prior_var, level), prior_var)
        cross = self.covariance(self.train_X, self.train_source, x, s)
        whitened = torch.linalg.solve_triangular(self._factor, cross, upper=False)
        mean = level + cross.T @ self._alpha
        return FunctionPosterior(mean, (prior_var - whitened.square().sum(0)).clamp_min(0.0))

    def difference_posterior(self, start: Any, ends: Any) -> FunctionPosterior:
        """Posterior of f_target(end_j) − f_target(start) for each row of `ends` (`m x d`).

        The two values are jointly Gaussian, so their difference is too:
            mean_j = (c_j − c_0)ᵀ α
            var_j  = k(e_j, e_j) + k(θ, θ) − 2 k(e_j, θ) − ‖L⁻¹ (c_j − c_0)‖²
        with c = Cov[y, f_target(·)] and k the target's prior covariance (gap included when
        the target has one). This is the exact probability that a step improves f, with no
        Lipschitz bound (HCI commitment `commitment="exact"`).
        """
        start = self._check_theta(start).reshape(1, -1)
        ends = _check_points(ends, self.dim, "ends")
        target = torch.full((1,), self.target, dtype=torch.long)
        targets = torch.full((ends.shape[0],), self.target, dtype=torch.long)
        k_start = self.covariance(start, target, start, target).reshape(())
        k_ends = self.covariance(ends, targets, ends, targets).diagonal()
        k_cross = self.covariance(ends, targets, start, target).reshape(-1)
        prior_var = (k_ends + k_start - 2.0 * k_cross).clamp_min(0.0)
        if self.n == 0:
            return FunctionPosterior(torch.zeros(ends.shape[0], dtype=DTYPE), prior_var)
        c_start = self.covariance(self.train_X, self.train_source, start, target)
        c_ends = self.covariance(self.train_X, self.train_source, ends, targets)
        diff = c_ends - c_start
        whitened = torch.linalg.solve_triangular(self._factor, diff, upper=False)
        mean = diff.T @ self._alpha
        return FunctionPosterior(mean, (prior_var - whitened.square().sum(0)).clamp_min(0.0))

    # ------------------------------------------------------------------ data updates
    def condition(self, new_X: Any, new_Y: Any, new_source: Any = None) -> Self:
        """Model with the observations appended, by a block extension of the Cholesky factor."""
        x_new = _check_points(new_X, self.dim, "new_X")
        y_new = _check_values(new_Y, x_new.shape[0], "new_Y")
        if new_source is None:
            s_new = torch.full((x_new.shape[0],), self.target, dtype=torch.long)
        else:
            s_new = torch.as_tensor(new_source, dtype=torch.long).reshape(-1)
            if s_new.numel() not in (1, x_new.shape[0]):
                raise ShapeError(
                    f"new_source has {s_new.numel()} entries for {x_new.shape[0]} inputs"
                )
            s_new = s_new.expand(x_new.shape[0])
        if bool(torch.any((s_new < 0) | (s_new >= self.n_sources))):
            raise ValueError(f"source index out of range [0, {self.n_sources}): {s_new.tolist()}")
        cross = self.covariance(self.train_X, self.train_source, x_new, s_new)
        corner = self._observation_covariance(x_new, s_new)
        factor = extend_cholesky(self._factor, cross, corner)
        return self._replace_data(
            torch.cat([self.train_X, x_new]),
            torch.cat([self.train_Y, y_new]),
            torch.cat([self.train_source, s_new]),
            factor,
        )

    def remove(self, index: int) -> Self:
        """Model without observation `index`, by a rank-one update of the Cholesky factor."""
        keep = [i for i in range(self.n) if i != index]
        if len(keep) == self.n:
            raise IndexError(f"observation index {index} out of range for {self.n} observations")
        return self._replace_data(
            self.train_X[keep],
            self.train_Y[keep],
            self.train_source[keep],
            delete_from_cholesky(self._factor, index),
        )

    def _check_source(self, source: int | None) -> int:
        """`source` (default: the target) as an index in [0, S)."""
        source = self.target if source is None else int(source)
        if not 0 <= source < self.n_sources:
            raise ValueError(f"source index {source} out of range [0, {self.n_sources})")
        return source

    def _check_theta(self, theta: Any) -> Tensor:
        theta = as_float64(theta).reshape(-1)
        if theta.numel() != self.dim:
            raise ShapeError(f"theta must have {self.dim} entries, got shape {tuple(theta.shape)}")
        return theta


def _kernel_state(kernel: SEKernel) -> dict[str, Any]:
    return {"lengthscale": kernel.lengthscale.numpy().copy(), "outputscale": kernel.outputscale}


def _kernel_from_state(state: Mapping[str, Any]) -> SEKernel:
    return SEKernel(_tensor(state["lengthscale"], np.float64, "lengthscale"), state["outputscale"])


def _layout(tensor: Tensor) -> str:
    """ "F" for a column-major matrix (as LAPACK returns), else "C" (made contiguous)."""
    if tensor.ndim == 2 and tensor.shape[0] > 1 and tensor.stride() == (1, tensor.shape[0]):
        return "F"
    return "C"


def _tensor(value: Any, dtype: Any, name: str, layout: str = "C") -> Tensor:
    if not isinstance(value, np.ndarray) or value.dtype != np.dtype(dtype):
        raise ValueError(f"model state entry {name} must be a {np.dtype(dtype)} array")
    if layout == "F" and value.ndim == 2:
        # A column-major tensor: the transpose of a contiguous copy of the transpose.
        return torch.from_numpy(np.ascontiguousarray(value.T).copy()).T
    if layout not in ("C", "F"):
        raise ValueError(f"unknown memory layout {layout!r} of model state entry {name}")
    return torch.from_numpy(np.ascontiguousarray(value).copy())


def _size(x: Any) -> int:
    return int(as_float64(x).numel())


def _empty(dim: int) -> Tensor:
    return torch.zeros(0, dim, dtype=DTYPE)


class DerivativeGP(MultiSourceDerivativeGP):
    """Single-source derivative GP with an SE-ARD kernel (paper eq. model_GIBO).

    Args:
        train_X: `n x d` inputs (n may be 0).
        train_Y: `n` values.
        lengthscale: `d` ARD lengthscales, or a scalar shared by all dimensions.
        outputscale: signal variance σ_f².
        noise: observation noise variance σ_n².
        mean: constant prior mean m (subtracted from the targets).

    Example:
        >>> gp = DerivativeGP(X, y, lengthscale=0.3, outputscale=1.0, noise=0.01)
        >>> mean, cov = gp.gradient_posterior(theta)
    """

    def __init__(
        self,
        train_X: Any,
        train_Y: Any,
        *,
        lengthscale: Any,
        outputscale: float,
        noise: float,
        mean: float = 0.0,
        dim: int | None = None,
    ) -> None:
        x = as_float64(train_X)
        if dim is None:
            lengthscale_t = as_float64(lengthscale).reshape(-1)
            if x.ndim == 2 and x.shape[1] > 0:  # an empty `0 x d` input still gives d
                dim = x.shape[1]
            elif lengthscale_t.numel() > 1:
                dim = lengthscale_t.numel()
            else:
                raise ShapeError("cannot infer the dimension: pass dim= or a vector lengthscale")
        super().__init__(
            train_X,
            train_Y,
            kernel=SEKernel.create(lengthscale, outputscale, dim),
            noise=noise,
            mean=mean,
            n_sources=1,
        )

    def to_botorch(self) -> Any:
        """An equivalent BoTorch `SingleTaskGP` (same data, fixed hyperparameters)."""
        from simtune.models.fitting import to_botorch_model

        return to_botorch_model(self)
