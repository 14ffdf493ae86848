"""Within-model synthetic benchmark: GP-sample objectives with a biased simulator.

The paper's synthetic experiments (Section "Synthetic experiments") tune 100 objectives
per dimension in ``d ∈ {4, 8, 12, 20, 32, 52}``. Each objective is the posterior mean of a GP
conditioned on a prior sample at 1000 Sobol points; its simulator adds an independent, smaller
GP "gap". ``mode="reference"`` reproduces the published generator, ``mode="corrected"`` the
paper's description; docs/synthetic.md lists every difference.

Example:
    >>> objective = make_objective(4, index=0, seed=0, mode="corrected")
    >>> sa = objective.solution_accuracy(objective.f([0.5] * 4))
"""

from __future__ import annotations

from simtune.tasks.synthetic.generation import (
    N_OPTIMIZER_STARTS,
    N_POINTS,
    PRIOR_JITTER,
    REFERENCE_SMOOTHING_NOISE,
    make_objective,
    make_objectives,
    sobol_points,
)
from simtune.tasks.synthetic.lengthscales import (
    DIMENSIONS,
    lengthscale_bounds,
    mean_distance,
    mean_lengthscale,
    sample_lengthscales,
)
from simtune.tasks.synthetic.objective import (
    GAP_OUTPUTSCALE,
    NOISE_STD,
    OUTPUTSCALE,
    Mode,
    SourceName,
    SyntheticObjective,
    ThetaLike,
)

__all__ = [
    "DIMENSIONS",
    "GAP_OUTPUTSCALE",
    "NOISE_STD",
    "N_OPTIMIZER_STARTS",
    "N_POINTS",
    "OUTPUTSCALE",
    "PRIOR_JITTER",
    "REFERENCE_SMOOTHING_NOISE",
    "Mode",
    "SourceName",
    "SyntheticObjective",
    "ThetaLike",
    "lengthscale_bounds",
    "make_objective",
    "make_objectives",
    "mean_distance",
    "mean_lengthscale",
    "sample_lengthscales",
    "sobol_points",
]
