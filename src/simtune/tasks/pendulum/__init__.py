"""Pendulum-on-robot task: tune the DMP feed-forward of an LQR-balanced pole to track a curve.

The robot (a base accelerating in the horizontal plane) balances a planar pendulum with the
paper's LQR and adds a rhythmic-DMP acceleration with 24 weights; the cost is the integrated
error of the pole tip against a Lissajous curve over 20 s (minimize). Two worlds are provided:
:data:`SIMULATOR` (the LQR design model) and :data:`REALITY` (a deliberately different robot).

Example:
    >>> import numpy as np
    >>> from simtune.tasks.pendulum import rollout_cost
    >>> round(rollout_cost(np.zeros(24), "simulator"), 4)
    3.0558
"""

from __future__ import annotations

from simtune.tasks.pendulum.cost import (
    COST_FORM_ALIASES,
    FALL_PENALTY,
    HOME,
    CostForm,
    check_cost_form,
    reference_trajectory,
    tip_position,
    tracking_cost,
)
from simtune.tasks.pendulum.dynamics import (
    CONTROL_PERIOD,
    GRAVITY,
    LQR_GAIN,
    linear_plant,
    lqr_gain,
    zoh_discretize,
)
from simtune.tasks.pendulum.policy import (
    DMP_FORM_ALIASES,
    EPISODE_LENGTH,
    N_STEPS,
    N_WEIGHTS,
    PUBLISHED_SAFE_BOX,
    PUBLISHED_SEARCH_BOX,
    SAFE_BOX,
    SEARCH_BOX,
    DmpForm,
    basis_matrix,
    check_dmp_form,
    dmp_acceleration,
    time_grid,
)
from simtune.tasks.pendulum.rollout import ModelKind, Rollout, SeedLike, rollout, rollout_cost
from simtune.tasks.pendulum.worlds import (
    GEOMETRY_2DB,
    GEOMETRY_2DC,
    REALITY,
    SIMULATOR,
    PendulumWorld,
    WorldName,
    resolve_world,
)

__all__ = [
    "CONTROL_PERIOD",
    "COST_FORM_ALIASES",
    "DMP_FORM_ALIASES",
    "EPISODE_LENGTH",
    "FALL_PENALTY",
    "GEOMETRY_2DB",
    "GEOMETRY_2DC",
    "GRAVITY",
    "HOME",
    "LQR_GAIN",
    "N_STEPS",
    "N_WEIGHTS",
    "PUBLISHED_SAFE_BOX",
    "PUBLISHED_SEARCH_BOX",
    "REALITY",
    "SAFE_BOX",
    "SEARCH_BOX",
    "SIMULATOR",
    "CostForm",
    "DmpForm",
    "ModelKind",
    "PendulumWorld",
    "Rollout",
    "SeedLike",
    "WorldName",
    "basis_matrix",
    "check_cost_form",
    "check_dmp_form",
    "dmp_acceleration",
    "linear_plant",
    "lqr_gain",
    "reference_trajectory",
    "resolve_world",
    "rollout",
    "rollout_cost",
    "time_grid",
    "tip_position",
    "tracking_cost",
    "zoh_discretize",
]
