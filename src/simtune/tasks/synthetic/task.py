"""One within-model objective as a :class:`simtune.tasks.protocol.Task` (maximize on [0, 1]^d).

    real(θ)   f(θ) + ε                 ε ~ N(0, 0.1²)
    sim(θ)    f(θ) + gap(θ) + ε
    score(θ)  f(θ)                     (noiseless; solution accuracy is its running best / f_max)
x0 = 0.5·1, bounds [0, 1]^d.

Noise: both sources draw, in call order, from one generator seeded by (seed, d, index, 7), the
benchmark's published stream. So the same seed and the same sequence of calls give the same
values, but a value depends on what was evaluated before (unlike the pendulum's and fancy_gym's
per-θ seeds): a synthetic trial is not meant to be resumed from a study mid-run (the benchmark
reruns a job from scratch). Drawing the noise per θ instead would change every published number.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from simtune.tasks.protocol import UnitCube
from simtune.tasks.synthetic.generation import make_objective
from simtune.tasks.synthetic.objective import (
    Generator,
    SyntheticObjective,
    check_generator,
)


def cached_objective(
    dim: int, index: int, objective_seed: int, generator: str
) -> SyntheticObjective:
    """The two-source objective (costly: two 1000-point Cholesky factors and an f_max search);
    consecutive jobs of a sweep share it (cached per canonical generator name)."""
    return _cached_objective(dim, index, objective_seed, check_generator(generator))


@lru_cache(maxsize=4)
def _cached_objective(
    dim: int, index: int, objective_seed: int, generator: Generator
) -> SyntheticObjective:
    return make_objective(dim, index, objective_seed, generator=generator, two_source=True)


class SyntheticTask(UnitCube):
    """Maximize a GP-sample objective whose simulator carries a GP gap (see the module docstring).

    Attributes:
        objective: the :class:`SyntheticObjective` (f, gap, lengthscales, f_max).
        seed: the noise stream's seed.
        noise: that stream (a generator shared by both sources).
    """

    direction = "maximize"

    def __init__(self, objective: SyntheticObjective, seed: int = 0) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.objective = objective
        self.seed = int(seed)
        self.noise = np.random.default_rng([self.seed, objective.dim, objective.index, 7])

    @property
    def name(self) -> str:
        """E.g. "synthetic-d04-f000"."""
        return f"synthetic-d{self.dim:02d}-f{self.objective.index:03d}"

    @property
    def dim(self) -> int:
        """Dimension d."""
        return self.objective.dim

    def real(self, theta: Any) -> float:
        """A noisy observation of f."""
        return float(self.objective.observe(theta, "real", self.noise))

    def sim(self, theta: Any) -> float:
        """A noisy observation of the simulator f + gap."""
        return float(self.objective.observe(theta, "sim", self.noise))

    def score(self, theta: Any) -> float:
        """The noiseless f."""
        return float(self.objective.f(theta))


def make_task(
    dim: int,
    index: int = 0,
    *,
    seed: int = 0,
    generator: str | None = None,
    objective_seed: int = 0,
) -> SyntheticTask:
    """Objective `index` of dimension `dim` (from `generator`, "published" by default, or
    "exact"; family seed `objective_seed`) with noise `seed`. The values "reference" and
    "corrected" of result files written before the rename are read as their new names."""
    chosen = check_generator("published" if generator is None else generator)
    return SyntheticTask(cached_objective(dim, index, objective_seed, chosen), seed)
