"""Every switch of the tasks, with the earlier names each accepts, in one table.

A switch chooses between two forms of a task and is named after what it switches (the
optimizer's `convention` is the only "reference" / "corrected" left). The earlier spellings
are still accepted where they are stored, in result files and configurations written before
the rename: each switch's `check` returns the canonical name (docs/deviations.md, "Names").
The tasks' modules re-export their switch with its earlier public names (`check_dmp_form`,
`DMP_FORM_ALIASES`, ...).
"""

from __future__ import annotations

from typing import Literal

from simtune.tasks.protocol import Switch

__all__ = [
    "COST_FORM_SWITCH",
    "DMP_FORM_SWITCH",
    "GENERATOR_SWITCH",
    "CostForm",
    "DmpForm",
    "Generator",
]

#: The pendulum policy's DMP: "normalized" (the paper's, h = 1) or "published" (the published
#: code's: h = 12, unnormalized, ×2).
DmpForm = Literal["normalized", "published"]
#: The pendulum's tracking cost: "l1" (the paper's) or "euclidean" (the published code's).
CostForm = Literal["l1", "euclidean"]
#: The synthetic objectives: "published" (the published generator) or "exact" (each objective
#: exactly its GP sample).
Generator = Literal["published", "exact"]

DMP_FORM_SWITCH: Switch[DmpForm] = Switch(
    "dmp", DmpForm, {"paper": "normalized", "reference": "published"}
)
COST_FORM_SWITCH: Switch[CostForm] = Switch(
    "cost", CostForm, {"paper": "l1", "reference": "euclidean"}
)
#: Its earlier names were the `mode` of files written before the rename.
GENERATOR_SWITCH: Switch[Generator] = Switch(
    "generator", Generator, {"reference": "published", "corrected": "exact"}
)
