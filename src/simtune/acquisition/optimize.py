"""Multi-start L-BFGS-B maximization of a batched, differentiable acquisition inside a box.

The recipe is BoTorch's `optimize_acqf` with q = 1 (raw Sobol samples, the best few as starts,
L-BFGS-B on all starts at once), written directly against a closed-form batched acquisition so
that one decision costs a few milliseconds instead of rebuilding a GPyTorch model per candidate.
Starts are the top raw samples (deterministic given the raw samples), not a Boltzmann draw.

The whole maximization runs inside :func:`simtune.threads.decision_threads` (single-threaded
by default): scipy's OpenBLAS pool and torch's OpenMP pool otherwise spin against each other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import minimize
from torch import Tensor

from simtune.models.kernels import DTYPE
from simtune.threads import decision_threads

Acquisition = Callable[[Tensor], Tensor]


@dataclass(frozen=True)
class Maximum:
    """Best point found and its acquisition value."""

    x: Tensor
    value: float


def maximize(
    acquisition: Acquisition,
    lower: Tensor,
    upper: Tensor,
    *,
    rng: np.random.Generator,
    num_restarts: int = 5,
    raw_samples: int = 64,
    maxiter: int = 200,
) -> Maximum:
    """Maximize `acquisition` (`m x d` → `m`) over the box [lower, upper].

    Args:
        acquisition: batched differentiable function of candidates. If it has a method
            `value_and_grad(x: np.ndarray) -> (values, gradients)` (`m x d` → `m`, `m x d`),
            L-BFGS-B uses that instead of torch autograd (the raw samples and the final
            candidates are still scored by calling it).
        lower: `d` lower bounds.
        upper: `d` upper bounds (equal bounds fix a coordinate).
        rng: generator that seeds the scrambled Sobol raw samples.
        num_restarts: number of L-BFGS-B starts (the best raw samples).
        raw_samples: number of Sobol points scored to choose the starts.
        maxiter: L-BFGS-B iteration limit.
    """
    with decision_threads():
        return _maximize(acquisition, lower, upper, rng, num_restarts, raw_samples, maxiter)


def _maximize(
    acquisition: Acquisition,
    lower: Tensor,
    upper: Tensor,
    rng: np.random.Generator,
    num_restarts: int,
    raw_samples: int,
    maxiter: int,
) -> Maximum:
    lower = lower.to(DTYPE).reshape(-1)
    upper = upper.to(DTYPE).reshape(-1)
    if not bool(torch.all(torch.isfinite(lower)) and torch.all(torch.isfinite(upper))):
        raise ValueError(f"box must be finite: lower {lower.tolist()}, upper {upper.tolist()}")
    if bool(torch.any(upper < lower)):
        raise ValueError(f"empty box: lower {lower.tolist()} > upper {upper.tolist()}")
    dim = lower.numel()
    engine = torch.quasirandom.SobolEngine(dim, scramble=True, seed=int(rng.integers(2**31 - 1)))
    raw = lower + (upper - lower) * engine.draw(raw_samples, dtype=DTYPE)
    with torch.no_grad():
        raw_values = acquisition(raw)
    order = torch.argsort(raw_values, descending=True)[: max(1, min(num_restarts, raw_samples))]
    starts = raw[order]
    best_raw = Maximum(raw[order[0]].clone(), float(raw_values[order[0]]))

    count = starts.shape[0]
    value_and_grad = getattr(acquisition, "value_and_grad", None)

    def objective(z: np.ndarray) -> tuple[float, np.ndarray]:
        if value_and_grad is not None:
            values, grads = value_and_grad(z.reshape(count, dim))
            return -float(np.sum(values)), -np.asarray(grads, dtype=np.float64).reshape(-1)
        x = torch.as_tensor(z, dtype=DTYPE).reshape(count, dim).requires_grad_(True)
        values = acquisition(x)
        total = -values.sum()
        (grad,) = torch.autograd.grad(total, x)
        return float(total.detach()), grad.reshape(-1).numpy().astype(np.float64)

    box = list(zip(lower.repeat(count).tolist(), upper.repeat(count).tolist(), strict=True))
    result = minimize(
        objective,
        starts.reshape(-1).numpy(),
        jac=True,
        method="L-BFGS-B",
        bounds=box,
        options={"maxiter": maxiter},
    )
    final = torch.as_tensor(result.x, dtype=DTYPE).reshape(count, dim)
    final = torch.minimum(torch.maximum(final, lower), upper)
    with torch.no_grad():
        values = acquisition(final)
    if not bool(torch.all(torch.isfinite(values))):
        return best_raw
    index = int(torch.argmax(values))
    if float(values[index]) < best_raw.value:
        return best_raw
    return Maximum(final[index].clone(), float(values[index]))
