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
and the best is queried).

What is BoTorch's and what is simtune's (query="support"), per decision, on a `SingleTaskGP`
with the known hyperparameters built from simtune's GP:

- the paths are BoTorch's: `draw_matheron_paths` (random Fourier prior, Matheron update, its
  Cholesky factor) with its random draws, bit for bit. Only its prior weights, Sobol normals of
  dimension F = 1024, come from :func:`sobol_normal_samples`, which reproduces BoTorch's
  `draw_sobol_normal_samples` bit for bit (the same draws from torch's generator) but scrambles
  only the direction numbers that L points use;
- the ascent is simtune's (:func:`ascend_paths`): the library's loop of
  `LocalEntropySearch._generate_pathwise_sequences` (P steps of torch's Adam with its defaults,
  clamping to the bounds, the early stop at `convergence_tol`) on the path tensors read out of the
  library's paths (:class:`SampledPaths`), with their analytic gradient (a sum of sines and
  cosines plus a sum of RBF terms) instead of module evaluations and autograd, all L paths in one
  tensor operation per step. The sequences equal the library's to rounding (1e-14 in the tests;
  tests/optimizers/test_les_paths.py checks them against the library at 1e-8);
- the subsampling of the support points is the library's (`_get_sequence_support_indices_batch`,
  with its random draws);
- α is simtune's, in closed form (:class:`~simtune.acquisition.local_entropy.LocalEntropy`,
  equal to the library's `forward` to 1e-9, including its observation noise), so the library's
  fantasy models are not built.

query="continuous" is the earlier simtune rule: the library's `LocalEntropySearch`, unchanged
(its own ascent by autograd), maximized by multi-start L-BFGS-B (num_restarts from
raw_samples).

Compute (one core of a busy 2-core CPU). The continuous rule took 397 s per 200-evaluation job at
d = 52 on average (docs/figures/synthetic/bo-baselines/time.md) with L = 16, P = 32, K = 4 and 3
restarts from 32 raw samples. The support rule needs one batched evaluation of α per decision;
its cost is drawing and ascending the paths. The library defaults (L = P = 128 Adam steps of
0.01, K = 8) took 1.8 s of CPU per decision with the library's ascent already with 20
observations; simtune defaults to L = 24 paths, P = 32 Adam steps of 0.02 (the same maximal path
length as 64 steps of 0.01) and K = 8 support points per path. With the library's ascent a
200-evaluation job took 50-64 CPU-s (d = 4-52; a 60-evaluation job at d = 4 spent 13.3 of its
16 CPU-s in `_generate_pathwise_sequences`); with :func:`ascend_paths` and
:func:`sobol_normal_samples` it takes 9-12, with the same queries to rounding and the same
SA@200 (docs/synthetic.md, "Compute settings of EI-BO and LES"). All settings are constructor
arguments. The decision runs with torch on one thread (`decision_threads(torch_intra_op=True)`).
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import logging
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch

from simtune.acquisition.local_entropy import LocalEntropy
from simtune.errors import MissingDependencyError
from simtune.models.kernels import DTYPE
from simtune.optimizers.base import OptimizerConfig
from simtune.optimizers.gp_baseline import BoundedGPBaselineConfig, GPBaseline
from simtune.threads import decision_threads

logger = logging.getLogger(__name__)

#: The query rules of LES (the `query` argument).
QUERY_RULES = ("support", "continuous")
#: The first BoTorch release with botorch_community's `LocalEntropySearch` (`simtune[les]`);
#: the library itself needs an older BoTorch only.
BOTORCH_FOR_LES = (0, 18)


def missing_library() -> str | None:
    """Why LES cannot run with the installed BoTorch (None when it can)."""
    try:
        installed = importlib.metadata.version("botorch")
    except importlib.metadata.PackageNotFoundError:
        installed = None
    release = tuple(int(part) for part in re.findall(r"\d+", installed or "")[:2])
    if installed is not None and release >= BOTORCH_FOR_LES:
        return None
    needed = ".".join(map(str, BOTORCH_FOR_LES))
    return (
        f"LES needs BoTorch >= {needed} (botorch_community's LocalEntropySearch); installed: "
        f"{'no botorch' if installed is None else 'botorch ' + installed}. "
        "Install it with: pip install 'simtune[les]'"
    )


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
            multi-start L-BFGS-B (uses num_restarts, raw_samples).
        num_restarts: L-BFGS-B starts for α (query="continuous" only).
        raw_samples: Sobol raw samples for α (query="continuous" only).
        seed: seed of the paths and raw samples.
    """

    method = "les"
    Config = LESConfig
    _config: LESConfig

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        reason = missing_library()
        if reason is not None:  # at construction, not at the first decision
            raise MissingDependencyError(reason)
        super()._start(x0, config)
        c = self._config
        self.num_path_samples = int(c.num_path_samples)
        self.num_descent_steps = int(c.num_descent_steps)
        self.learning_rate = float(c.learning_rate)
        self.sequence_subsample_size = int(c.sequence_subsample_size)
        self.query = c.query

    @property
    def theta(self) -> np.ndarray:
        """The recommendation: the best posterior-mean point among the data."""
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
                with _seeded_cpu_generator(seed):
                    sampler = _sequence_sampler()(self._botorch_model(), **arguments)
                support = torch.stack(sampler.sequence_X_per_path).detach()  # L x K x d
                candidates = support.reshape(-1, self.dim)
                with torch.no_grad():
                    values = LocalEntropy(self.model, support)(candidates)
                index = int(torch.argmax(values))
                x, information = candidates[index].numpy().copy(), float(values[index])
            else:
                from botorch.utils.sampling import manual_seed
                from botorch_community.acquisition import LocalEntropySearch

                with manual_seed(seed):
                    acquisition = LocalEntropySearch(self._botorch_model(), **arguments)
                x, information = self._maximize_botorch(acquisition, lower, upper)
        logger.debug("LES: incumbent %s, information %.4g", incumbent.tolist(), information)
        return x


@dataclass(frozen=True)
class SampledPaths:
    """L posterior sample paths drawn by BoTorch's `draw_matheron_paths`, as plain tensors.

    For a `SingleTaskGP` with a `ScaleKernel(RBFKernel)` (ARD lengthscales ℓ, outputscale σ²,
    constant mean m, no transforms), BoTorch's Matheron path ℓ is

        f̃_ℓ(x) = m + a Σ_i [u_ℓi sin(ω_i·z) + u_ℓ,i+F/2 cos(ω_i·z)] + Σ_j v_ℓj k(x, X_j),
        z = x / ℓ,  a = σ √(2/F),  k(x, x') = σ² exp(−½ ‖(x − x')/ℓ‖²),

    F the number of Fourier features (ω_i the `F/2 x d` frequencies, u the `L x F` prior
    weights) and v the `L x n` weights of the Matheron update on the training inputs X.
    :meth:`from_library` reads these tensors out of the library's path; :meth:`values` and
    :meth:`gradient` evaluate the paths and their gradients without autograd, batched over L.
    """

    frequencies: torch.Tensor  # F/2 x d
    prior_weights: torch.Tensor  # L x F (sine block, then cosine block)
    amplitude: torch.Tensor  # a = σ √(2/F)
    inverse_lengthscale: torch.Tensor  # d
    outputscale: torch.Tensor  # σ²
    mean: torch.Tensor  # m
    points: torch.Tensor  # n x d
    update_weights: torch.Tensor  # L x n

    if TYPE_CHECKING:  # derived in `__post_init__`, not fields (declared for the type checker)
        _scaled_frequencies: torch.Tensor = field(init=False)
        _sine: torch.Tensor = field(init=False)
        _cosine: torch.Tensor = field(init=False)
        _scaled_points: torch.Tensor = field(init=False)
        _inverse_lengthscale_squared: torch.Tensor = field(init=False)
        _point_norms: torch.Tensor = field(init=False)

    def __post_init__(self) -> None:
        # Derived once per draw (the ascent evaluates the gradient P times).
        half = self.frequencies.shape[0]
        derived = {
            "_scaled_frequencies": self.frequencies * self.inverse_lengthscale,  # ω_i/ℓ
            "_sine": self.prior_weights[:, :half],
            "_cosine": self.prior_weights[:, half:],
            "_scaled_points": self.points * self.inverse_lengthscale,  # X_j/ℓ
            "_inverse_lengthscale_squared": self.inverse_lengthscale**2,
        }
        derived["_point_norms"] = derived["_scaled_points"].square().sum(-1)
        for name, value in derived.items():
            object.__setattr__(self, name, value)

    @classmethod
    def from_library(cls, paths: Any, model: Any) -> SampledPaths:
        """The tensors of `paths`, a `MatheronPath` drawn on `model` (see the class docstring).

        Raises:
            ValueError: if `paths` or `model` is not of the structure above (another kernel,
                transforms, or a BoTorch version whose paths are built differently).
        """
        from botorch.sampling.pathwise.features.maps import KernelEvaluationMap, KernelFeatureMap
        from botorch.sampling.pathwise.paths import GeneralizedLinearPath
        from botorch.sampling.pathwise.utils import InverseLengthscaleTransform
        from gpytorch.kernels import RBFKernel, ScaleKernel
        from gpytorch.means import ConstantMean

        covar = model.covar_module
        prior, update = paths["prior_paths"], paths["update_paths"]
        checks = {  # in order: each may rely on the ones before
            "the model's kernel is ScaleKernel(RBFKernel)": lambda: (
                isinstance(covar, ScaleKernel) and type(covar.base_kernel) is RBFKernel
            ),
            "the kernels have no active_dims": lambda: (
                covar.active_dims is None and covar.base_kernel.active_dims is None
            ),
            "the model has a constant mean": lambda: isinstance(model.mean_module, ConstantMean),
            "the model and the paths have no transforms": lambda: (
                getattr(model, "input_transform", None) is None
                and getattr(model, "outcome_transform", None) is None
                and _untransformed(paths)
            ),
            "the prior path is generalized-linear in Fourier features": lambda: (
                isinstance(prior, GeneralizedLinearPath)
                and isinstance(prior.feature_map, KernelFeatureMap)
                and prior.feature_map.bias is None
                and isinstance(prior.feature_map.input_transform, InverseLengthscaleTransform)
                and prior.feature_map.input_transform.kernel is covar.base_kernel
                and prior.bias_module is model.mean_module
                and _untransformed(prior)
            ),
            "the update path is generalized-linear in kernel evaluations": lambda: (
                isinstance(update, GeneralizedLinearPath)
                and isinstance(update.feature_map, KernelEvaluationMap)
                and update.feature_map.kernel is covar
                and update.bias_module is None
                and _untransformed(update.feature_map)
                and _untransformed(update)
            ),
        }
        for name, check in checks.items():
            if not check():
                raise ValueError(
                    "LES's path ascent needs BoTorch Matheron paths of a known structure; "
                    f"not the case: {name}"
                )
        frequencies = prior.feature_map.weight.detach()
        prior_weights = prior.weight.detach()
        num_features = prior_weights.shape[-1]
        if frequencies.ndim != 2 or prior_weights.ndim != 2 or 2 * len(frequencies) != num_features:
            raise ValueError(
                "LES's path ascent needs F/2 x d frequencies and L x F prior weights, got "
                f"{tuple(frequencies.shape)} and {tuple(prior_weights.shape)}"
            )
        outputscale = covar.outputscale.detach()
        return cls(
            frequencies=frequencies,
            prior_weights=prior_weights,
            amplitude=outputscale.sqrt() * (2.0 / num_features) ** 0.5,
            inverse_lengthscale=covar.base_kernel.lengthscale.detach().reshape(-1).reciprocal(),
            outputscale=outputscale,
            mean=model.mean_module.constant.detach().reshape(()),
            points=update.feature_map.points.detach(),
            update_weights=update.weight.detach(),
        )

    def _kernel(self, x: torch.Tensor) -> torch.Tensor:
        """k(x, X_j) for points `x` (`... x d`): `... x n` (squared distances expanded)."""
        z = x * self.inverse_lengthscale
        squared = (
            z.square().sum(-1, keepdim=True) - 2.0 * z @ self._scaled_points.T + self._point_norms
        )
        return self.outputscale * torch.exp(-0.5 * squared.clamp_min(0.0))

    def values(self, x: torch.Tensor) -> torch.Tensor:
        """f̃_ℓ at `L x m x d` points (path ℓ at `x[ℓ]`): `L x m`."""
        phases = x @ self._scaled_frequencies.T  # L x m x F/2
        prior = self.amplitude * (
            (torch.sin(phases) * self._sine.unsqueeze(-2)).sum(-1)
            + (torch.cos(phases) * self._cosine.unsqueeze(-2)).sum(-1)
        )
        update = (self._kernel(x) * self.update_weights.unsqueeze(-2)).sum(-1)
        return self.mean + prior + update

    def gradient(self, x: torch.Tensor) -> torch.Tensor:
        """∇f̃_ℓ at path ℓ's point `x[ℓ]` (`L x d` points): `L x d`.

        a Σ_i [u_ℓi cos(ω_i·z) − u_ℓ,i+F/2 sin(ω_i·z)] ω_i/ℓ − Σ_j v_ℓj k(x, X_j) (x − X_j)/ℓ².
        """
        phases = x @ self._scaled_frequencies.T  # L x F/2
        slopes = torch.cos(phases) * self._sine - torch.sin(phases) * self._cosine
        gradient = (self.amplitude * slopes) @ self._scaled_frequencies
        if self.points.shape[0] == 0:
            return gradient
        weights = self.update_weights * self._kernel(x)  # L x n
        pull = weights.sum(-1, keepdim=True) * x - weights @ self.points
        return gradient - pull * self._inverse_lengthscale_squared


def _untransformed(module: Any) -> bool:
    """Whether a BoTorch path or feature map has neither an input nor an output transform."""
    return module.input_transform is None and module.output_transform is None


def ascend_paths(
    paths: SampledPaths,
    start: torch.Tensor,
    *,
    steps: int,
    learning_rate: float,
    bounds: torch.Tensor | None,
    convergence_tol: float | None,
    maximize: bool = True,
) -> torch.Tensor:
    """The ascent sequences of `LocalEntropySearch._generate_pathwise_sequences`: `L x T x d`.

    Each path starts at `start` (`d`) and takes up to `steps` steps of `torch.optim.Adam`
    (default betas and eps) with `learning_rate`, clamped to `bounds` (`2 x d`) after each step,
    stopping early once every path moved at most `convergence_tol` in one step; T − 1 steps
    were taken. The library's loop evaluates the paths through the BoTorch modules and
    differentiates them by autograd; here the gradient is :meth:`SampledPaths.gradient` and
    Adam's update is written out with the same tensor operations as torch's single-tensor Adam,
    so the sequences agree with the library's to rounding.
    """
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    num_paths = paths.prior_weights.shape[0]
    x = start.reshape(1, -1).expand(num_paths, -1).clone()
    exp_avg = torch.zeros_like(x)
    exp_avg_sq = torch.zeros_like(x)
    history = [x.clone()]
    previous = x.clone()
    for step in range(1, steps + 1):
        gradient = paths.gradient(x)
        if maximize:
            gradient = -gradient  # Adam minimizes −Σ_ℓ f̃_ℓ
        exp_avg.lerp_(gradient, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(gradient, gradient, value=1 - beta2)
        step_size = learning_rate / (1 - beta1**step)
        denominator = (exp_avg_sq.sqrt() / (1 - beta2**step) ** 0.5).add_(eps)
        x.addcdiv_(exp_avg, denominator, value=-step_size)
        if bounds is not None:
            x.clamp_(min=bounds[0], max=bounds[1])
        history.append(x.clone())
        if convergence_tol is not None:
            if torch.all(torch.linalg.norm(x - previous, dim=-1) <= convergence_tol):
                break
            previous.copy_(x)
    return torch.stack(history, dim=1)


@contextlib.contextmanager
def _seeded_cpu_generator(seed: int) -> Iterator[None]:
    """torch's global CPU generator seeded with `seed` inside, restored afterwards: the CPU part
    of `botorch.utils.sampling.manual_seed` (the same draws), without `torch.manual_seed`'s
    queued seeding of accelerator generators (a captured stack trace per call, ~3 ms)."""
    state = torch.get_rng_state()
    try:
        torch.default_generator.manual_seed(seed)
        yield
    finally:
        torch.set_rng_state(state)


#: Bits of torch's Sobol engine (`torch.quasirandom.SobolEngine.MAXBIT`).
_SOBOL_BITS = 30


def sobol_normal_samples(n: int, d: int, dtype: torch.dtype = DTYPE) -> torch.Tensor:
    """BoTorch's `draw_sobol_normal_samples(d=d, n=n, dtype=dtype)` (no seed), bit for bit.

    The same draws from torch's global generator (the scrambling's shift and lower-triangular
    matrices of `SobolEngine(d, scramble=True)`), the same Sobol points and the same inverse
    normal transform, but only the direction numbers that n points use are scrambled
    (⌈log₂ n⌉ of the engine's 30 per dimension): torch's engine scrambles all 30, which for
    BoTorch's d = 1024 prior weights of a sample path was half of the cost of
    `draw_matheron_paths`.
    """
    bits = _SOBOL_BITS
    # SobolEngine._scramble with no seed: the shift, then the matrices, from the global generator.
    shift_bits = torch.randint(2, (d, bits))
    shift = torch.mv(shift_bits, torch.pow(2, torch.arange(0, bits)))
    # (uint8 draws the same values as the engine's int64 with the same generator use.)
    matrices = torch.randint(2, (d, bits, bits), dtype=torch.uint8).tril_()
    matrices.diagonal(0, -2, -1).fill_(1)
    matrices = matrices.to(DTYPE)
    used = max(1, (n - 1).bit_length())
    state = torch.zeros(d, bits, dtype=torch.long)
    torch._sobol_engine_initialize_state_(state, d)
    # Scrambled direction number (torch's `_sobol_engine_scramble_`): its bit bits − 1 − p is
    # the parity of Σ_k M[p, k] · bit_{bits−1−k}(v), M the lower-triangular matrix with unit
    # diagonal; a GF(2) matrix product, here as a float64 one (exact) taken mod 2.
    positions = torch.arange(bits - 1, -1, -1)
    direction_bits = (state[:, :used].unsqueeze(-2) >> positions.unsqueeze(-1)) & 1
    products = (matrices @ direction_bits.to(DTYPE)).to(torch.long) & 1  # d x bits x used
    scrambled = (products << positions.unsqueeze(-1)).sum(-2)  # d x used
    # Point i (Gray-code order, as the engine draws them): the shift XOR the scrambled direction
    # numbers of the set bits of gray(i) = i ^ (i >> 1). The first point is the engine's
    # `_first_point`, computed in the default dtype as there.
    index = torch.arange(1, n)
    gray = index ^ (index >> 1)
    quasi = shift.expand(n - 1, d).clone()
    for bit in range(used):
        quasi ^= ((gray >> bit) & 1).unsqueeze(-1) * scrambled[:, bit]
    first = (shift / 2**bits).reshape(1, -1).to(dtype)
    samples = torch.cat([first, quasi.to(dtype) * (1.0 / 2**bits)], dim=-2)
    # NormalQMCEngine(inv_transform=True).draw
    v = 0.5 + (1 - torch.finfo(samples.dtype).eps) * (samples - 0.5)
    return torch.erfinv(2 * v - 1) * math.sqrt(2)


def _sobol_normal_weights(shape: torch.Size) -> torch.Tensor:
    """The prior weights of `draw_kernel_feature_paths`' default: Sobol normals, `n x F`
    reshaped to `shape` (n the product of its leading sizes, F its last)."""
    return sobol_normal_samples(math.prod(shape[:-1]), shape[-1]).reshape(shape)


def draw_library_paths(model: Any, num_paths: int) -> Any:
    """`draw_matheron_paths(model, torch.Size([num_paths]))` of BoTorch, bit for bit (the same
    global-generator draws and tensors), with the prior weights from
    :func:`sobol_normal_samples`."""
    from botorch.sampling.pathwise import draw_kernel_feature_paths, draw_matheron_paths

    with torch.no_grad():
        return draw_matheron_paths(
            model=model,
            sample_shape=torch.Size([num_paths]),
            prior_sampler=functools.partial(
                draw_kernel_feature_paths, weight_generator=_sobol_normal_weights
            ),
        )


@functools.cache
def _sequence_sampler() -> type:
    """BoTorch's `LocalEntropySearch`, reduced to its sampling of the support points (made on
    first use: botorch_community is imported only when LES decides)."""
    from botorch_community.acquisition import LocalEntropySearch

    class SequenceSampler(LocalEntropySearch):
        """`LocalEntropySearch` without its fantasy models (:class:`LocalEntropy` computes α).

        The paths are the library's (`draw_matheron_paths`, its random draws) and so is the
        subsampling of the support points (`_get_sequence_support_indices_batch`, its random
        draws); the Adam ascent of the paths is :func:`ascend_paths`, the library's loop without
        autograd and without the BoTorch modules' evaluation overhead."""

        def _build_conditioned_models(self) -> None:
            if self.optimizer_cls is not torch.optim.Adam or self.optimizer_kwargs:
                raise ValueError("LES's path ascent is torch.optim.Adam with its defaults")
            drawn = draw_library_paths(self.model, self.num_path_samples)
            with torch.no_grad():
                sequences = ascend_paths(
                    SampledPaths.from_library(drawn, self.model),
                    self.x_incumbent.reshape(-1),
                    steps=self.num_descent_steps,
                    learning_rate=self.learning_rate,
                    bounds=self.bounds,
                    convergence_tol=self.convergence_tol,
                    maximize=self.maximize,
                )  # L x T x d
                indices = self._get_sequence_support_indices_batch(X_paths=sequences)
                support = torch.gather(
                    sequences, 1, indices.unsqueeze(-1).expand(-1, -1, sequences.shape[-1])
                )
            self.sequence_X_per_path = list(support.unbind(dim=0))

    return SequenceSampler
