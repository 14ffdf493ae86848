"""High-confidence improvement: the probability that a gradient step improves the objective.

Notation (paper Lemma 1, Theorem 2, eq. dist):
    g ~ N(μ, Σ): belief over the gradient ∇f(θ) (ascent convention: we maximize f)
    s: the step that will be taken, θ ← θ + s;  ŝ = s / ‖s‖
    L: Lipschitz constant of ∇f
    Lemma 1: f(θ + s) > f(θ) whenever ⟨ŝ, ∇f⟩ > (L/2) ‖s‖
    corrected:  p = Pr[⟨ŝ, g⟩ > (L/2)‖s‖] = Φ((ŝᵀμ − L‖s‖/2) / √(ŝᵀΣŝ))
    reference:  p = Φ((ŝᵀμ − L‖s‖/2) / (ŝᵀΣŝ))     (the projected *variance* used as the std)

In the published code the check is applied to s = η μ whatever step is then taken; the
reference optimizer therefore passes `step = eta * mean`. With that step the reference value
is the code's 1 − Φ((Lη‖μ‖/2 − ‖μ‖)/v), and it reproduces the paper's toy numbers 97 % / 76 %.

Commitment rules (`CommitmentRule.rule`; docs/deviations.md H5, H7, H11):
    marginal    p̄ = mean over draws z_k of the hyperparameter posterior of Φ(m_k/√v_k): the
                exact probability averaged over what the data leave uncertain about the kernel's
                scale, the noise and the gap (simtune.models.hyperposterior)
    exact       p = Φ(m/√v), with m and v the posterior mean and variance of f(θ+s) − f(θ):
                the two values are jointly Gaussian under the GP, so no bound is needed
    lipschitz   Lemma 1 with an L that really bounds the curvature for the SE kernel:
                p = Φ((ŝᵀμ − L‖s‖/2)/√(ŝᵀΣŝ)) − ε, where the prior probability that −f'' exceeds
                L anywhere on the segment θ → θ+s is at most ε (Rice's formula)
    heuristic   Lemma 1 with the published L = σ_f²/mean(l) (what the reference convention uses)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from simtune.errors import CommitmentInfeasibleWarning, ShapeError

Convention = Literal["corrected", "reference"]
CONVENTIONS = ("corrected", "reference")
Rule = Literal["marginal", "exact", "lipschitz", "heuristic"]
RULES = ("marginal", "exact", "lipschitz", "heuristic")


def _as_array(value: Any, name: str) -> np.ndarray:
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    array = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        bad = int(np.size(array) - np.count_nonzero(np.isfinite(array)))
        raise ValueError(f"{name} contains {bad} non-finite entries (of {np.size(array)})")
    return array


def _normal_cdf(z: float) -> float:
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


def improvement_probability(
    mean: Any,
    cov: Any,
    step: Any,
    lipschitz: float,
    convention: Convention = "corrected",
) -> float:
    """Probability that the ascent step `step` improves f under the belief N(mean, cov).

    p = Φ((ŝᵀμ − L‖s‖/2) / √(ŝᵀΣŝ)) (`corrected`), or with ŝᵀΣŝ in place of its square root
    (`reference`, as in the published code).

    Args:
        mean: `d` gradient mean μ (numpy array or torch tensor).
        cov: `d x d` gradient covariance Σ.
        step: `d` ascent step s (θ ← θ + s). A zero step cannot improve: the result is 0.
        lipschitz: Lipschitz constant L ≥ 0 of the gradient.
        convention: "corrected" or "reference".

    Returns:
        A probability in [0, 1]; never NaN (a degenerate belief gives 0 or 1).
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    mu = _as_array(mean, "mean").reshape(-1)
    sigma = _as_array(cov, "cov")
    s = _as_array(step, "step").reshape(-1)
    d = mu.shape[0]
    if sigma.shape != (d, d) or s.shape != (d,):
        raise ShapeError(
            f"mean {mu.shape}, cov {sigma.shape} and step {s.shape} must be d, d x d and d"
        )
    lipschitz = float(lipschitz)
    if not math.isfinite(lipschitz) or lipschitz < 0:
        raise ValueError(f"lipschitz must be a finite non-negative number, got {lipschitz}")
    norm = float(np.linalg.norm(s))
    if norm == 0.0:
        return 0.0
    direction = s / norm
    margin = float(direction @ mu) - 0.5 * lipschitz * norm
    variance = max(float(direction @ sigma @ direction), 0.0)
    scale = variance if convention == "reference" else math.sqrt(variance)
    if scale == 0.0:
        return 1.0 if margin > 0 else 0.0
    return _normal_cdf(margin / scale)


def exact_improvement_probability(mean: Any, variance: Any) -> np.ndarray:
    """Φ(m/√v) per step: the probability that f(θ+s) − f(θ) ~ N(m, v) is positive.

    A zero-variance difference gives 1 for m > 0 and 0 otherwise.
    """
    m = _as_array(mean, "mean").reshape(-1)
    v = np.maximum(_as_array(variance, "variance").reshape(-1), 0.0)
    if m.shape != v.shape:
        raise ShapeError(f"mean {m.shape} and variance {v.shape} must have the same shape")
    std = np.sqrt(v)
    out = np.where(m > 0, 1.0, 0.0)
    positive = std > 0
    z = np.divide(m, std, out=np.zeros_like(m), where=positive)
    out[positive] = [_normal_cdf(float(value)) for value in z[positive]]
    return out


def _line_spectral_moments(
    kernels: Sequence[tuple[Any, float]], direction: np.ndarray
) -> tuple[float, float]:
    """Variances of the 2nd and 3rd derivative of t -> f(θ + t·u), ‖u‖ = 1.

    For f ~ GP(0, Σ_k SE(l_k, σ_k²)) the restriction to a line is 1-D SE with
    1/ℓ² = Σ_j u_j²/l_j², whose 2nd derivative has variance 3σ²/ℓ⁴ and whose 3rd derivative
    has variance 15σ²/ℓ⁶ (the kernel's 4th and 6th derivatives at 0); independent terms add.
    """
    lambda0 = lambda2 = 0.0
    for lengthscale, outputscale in kernels:
        inverse_sq = float(np.sum(direction**2 / np.square(_as_array(lengthscale, "l"))))
        lambda0 += 3.0 * float(outputscale) * inverse_sq**2
        lambda2 += 15.0 * float(outputscale) * inverse_sq**3
    return lambda0, lambda2


def curvature_bound(
    kernels: Sequence[tuple[Any, float]], direction: Any, length: float, risk: float
) -> float:
    """L with Pr[max over t in [0, length] of −∂²f(θ + t·u)/∂t² > L] ≤ `risk` (prior).

    Rice's formula bounds the probability that a stationary Gaussian process h (here the
    second derivative along the line, variance λ₀, derivative variance λ₂) exceeds L somewhere
    on an interval of length T by
        Φ̄(L/√λ₀) + T √(λ₂/λ₀) / (2π) · exp(−L²/(2λ₀)),
    and L solves "bound = risk" by bisection. `kernels` are the (lengthscale, outputscale)
    pairs of the independent SE terms of the function whose step is checked.
    """
    if not 0.0 < risk < 1.0:
        raise ValueError(f"risk must lie in (0, 1), got {risk}")
    u = _as_array(direction, "direction").reshape(-1)
    norm = float(np.linalg.norm(u))
    if norm == 0.0:
        raise ValueError("direction must be non-zero")
    if not (math.isfinite(length) and length >= 0):
        raise ValueError(f"length must be finite and non-negative, got {length}")
    lambda0, lambda2 = _line_spectral_moments(kernels, u / norm)
    rate = float(length) * math.sqrt(lambda2 / lambda0) / (2.0 * math.pi)

    def excess(z: float) -> float:
        return 0.5 * math.erfc(z / math.sqrt(2.0)) + rate * math.exp(-0.5 * z * z) - risk

    low, high = 0.0, 1.0
    while excess(high) > 0.0:
        high *= 2.0
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if excess(middle) > 0.0 else (low, middle)
    return high * math.sqrt(lambda0)


def lipschitz_heuristic(lengthscale: Any, outputscale: float) -> float:
    """The published code's gradient-Lipschitz estimate L = σ_f² / mean(l).

    It is an ad-hoc constant (dimensionally σ_f²/l, not the σ_f/l² scale of the SE kernel's
    second derivatives) kept because the reference experiments use it.
    """
    lengthscale = _as_array(lengthscale, "lengthscale").reshape(-1)
    return float(outputscale) / float(np.mean(lengthscale))


@dataclass(frozen=True)
class CommitmentRule:
    """HCI commitment: stop querying once the improvement probability exceeds `alpha`.

    Attributes:
        alpha: required confidence, in (0, 1).
        lipschitz: for `rule="heuristic"`: a fixed L, or "heuristic" for σ_f²/mean(l) of the
            current kernel.
        convention: "corrected" or "reference" (see :func:`improvement_probability`).
        rule: "marginal" (Φ(m/√v) averaged over the hyperparameter posterior), "exact"
            (Φ(m/√v) of the improvement f(θ+s) − f(θ)), "lipschitz" (Lemma 1 with
            the Rice bound of :func:`curvature_bound`) or "heuristic" (Lemma 1 with `lipschitz`;
            the only rule of the reference convention).
        risk: for `rule="lipschitz"`: the prior probability ε that the curvature bound fails,
            subtracted from the gradient probability (default (1 − α)/2).
    """

    alpha: float = 0.95
    lipschitz: float | str = "heuristic"
    convention: Convention = "corrected"
    rule: Rule = "heuristic"
    risk: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 < float(self.alpha) < 1.0:
            raise ValueError(f"alpha must lie in (0, 1), got {self.alpha}")
        if isinstance(self.lipschitz, str):
            if self.lipschitz != "heuristic":
                raise ValueError(
                    f"lipschitz must be a number or 'heuristic', got {self.lipschitz!r}"
                )
        elif not (math.isfinite(float(self.lipschitz)) and float(self.lipschitz) >= 0):
            raise ValueError(f"lipschitz must be finite and non-negative, got {self.lipschitz}")
        if self.convention not in CONVENTIONS:
            raise ValueError(f"convention must be one of {CONVENTIONS}, got {self.convention!r}")
        if self.rule not in RULES:
            raise ValueError(f"commitment must be one of {RULES}, got {self.rule!r}")
        if self.convention == "reference" and self.rule != "heuristic":
            raise ValueError(
                f"convention='reference' reproduces the published rule (commitment='heuristic'); "
                f"commitment={self.rule!r} needs convention='corrected'"
            )
        if self.risk is not None and not 0.0 < float(self.risk) < 1.0 - float(self.alpha):
            raise ValueError(f"risk must lie in (0, 1 - alpha) = (0, {1 - self.alpha:.3g})")

    @property
    def curvature_risk(self) -> float:
        """ε of the lipschitz rule."""
        return (1.0 - float(self.alpha)) / 2.0 if self.risk is None else float(self.risk)

    def lipschitz_constant(self, lengthscale: Any, outputscale: float) -> float:
        """The L of the heuristic rule for a kernel with these hyperparameters."""
        if isinstance(self.lipschitz, str):
            return lipschitz_heuristic(lengthscale, outputscale)
        return float(self.lipschitz)

    def probability(self, mean: Any, cov: Any, step: Any, lipschitz: float) -> float:
        """Lemma-1 improvement probability of `step` under N(mean, cov) with a given L."""
        return improvement_probability(mean, cov, step, lipschitz, self.convention)

    def step_probabilities(
        self, model: Any, theta: Any, mean: Any, cov: Any, steps: Any, hyper: Any = None
    ) -> np.ndarray:
        """Improvement probability of each row of `steps` (ascent steps from `theta`).

        Args:
            model: a :class:`~simtune.models.gp.MultiSourceDerivativeGP` (its target is f).
            theta: `d` current point.
            mean: the gradient posterior's mean at `theta` (Lemma-1 rules).
            cov: its covariance.
            steps: `m x d` candidate steps.
            hyper: for rule "marginal", the
                :class:`~simtune.models.hyperposterior.HyperPosterior` of the model's data.
        """
        steps = _as_array(steps, "steps").reshape(-1, np.size(theta))
        norms = np.linalg.norm(steps, axis=1)
        out = np.zeros(steps.shape[0])
        live = norms > 0
        if not live.any():
            return out
        if self.rule == "marginal":
            if hyper is None:
                raise ValueError("commitment 'marginal' needs the hyperparameter posterior")
            theta_np = _as_array(theta, "theta").reshape(-1)
            out[live] = hyper.improvement_probabilities(theta_np, theta_np + steps[live])
            return out
        if self.rule == "exact":
            theta_np = _as_array(theta, "theta").reshape(-1)
            difference = model.difference_posterior(theta_np, theta_np + steps[live])
            out[live] = exact_improvement_probability(difference.mean, difference.variance)
            return out
        kernel = model.kernel
        for index in np.flatnonzero(live):
            step = steps[index]
            if self.rule == "heuristic":
                lipschitz = self.lipschitz_constant(kernel.lengthscale, kernel.outputscale)
                out[index] = self.probability(mean, cov, step, lipschitz)
                continue
            terms = [(kernel.lengthscale, kernel.outputscale)]
            gap = model.gaps.get(model.target)
            if gap is not None:
                terms.append((gap.lengthscale, gap.outputscale))
            risk = self.curvature_risk
            lipschitz = curvature_bound(terms, step, float(norms[index]), risk)
            gradient = improvement_probability(mean, cov, step, lipschitz, "corrected")
            out[index] = max(0.0, gradient - risk)
        return out

    def warn_if_infeasible(self, lipschitz: float, eta: float) -> bool:
        """Warn (and return True) when L·η/2 ≥ 1, which makes Pr ≤ 1/2 < α for s = ημ."""
        if lipschitz * eta / 2.0 >= 1.0:
            warnings.warn(
                f"HCI commitment can never hold: L*eta/2 = {lipschitz:.4g}*{eta:.4g}/2 = "
                f"{lipschitz * eta / 2:.4g} >= 1, so the threshold L*eta*|mu|/2 exceeds the mean "
                f"|mu| and the improvement probability stays <= 0.5 < alpha = {self.alpha}. "
                "Updates with this step size will use the full query cap. Lower eta or L.",
                CommitmentInfeasibleWarning,
                stacklevel=3,
            )
            return True
        return False
