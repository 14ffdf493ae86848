"""Within-model synthetic benchmark: GP-sample objectives with a biased simulator.

The paper's synthetic experiments (Section "Synthetic experiments") tune 100 objectives
per dimension in ``d ∈ {4, 8, 12, 20, 32, 52}``. Each objective is the posterior mean of a GP
conditioned on a prior sample at 1000 Sobol points; its simulator adds an independent, smaller
GP "gap". ``generator="published"`` reproduces the published generator; ``generator="exact"``
follows the paper's description: each objective is exactly its GP sample (a jitter instead of
the published smoothing noise), with its own lengthscales, shared by its gap. docs/synthetic.md
lists every difference. (The values ``"reference"`` / ``"corrected"`` of result files
written before the rename are read as their new names.)

The package exports the public names (``__all__``) of its modules ``generation``,
``lengthscales`` and ``objective``.

Example:
    >>> objective = make_objective(4, index=0, seed=0, generator="exact")
    >>> sa = objective.solution_accuracy(objective.f([0.5] * 4))
"""

from __future__ import annotations

from simtune.tasks.synthetic import generation, lengthscales, objective
from simtune.tasks.synthetic.generation import *  # noqa: F403
from simtune.tasks.synthetic.lengthscales import *  # noqa: F403
from simtune.tasks.synthetic.objective import *  # noqa: F403

__all__ = [*generation.__all__, *lengthscales.__all__, *objective.__all__]
