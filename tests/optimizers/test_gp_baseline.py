"""The constructor path the GP baselines share (`GPBaseline`)."""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np
import pytest

from simtune.optimizers import CRBO, EIBO, LES, TuRBO
from simtune.optimizers.base import arguments_of
from simtune.optimizers.gp_baseline import GPBaseline

BOUNDS = ([0.0, 0.0], [1.0, 1.0])


@pytest.mark.parametrize("cls", [EIBO, CRBO, TuRBO, LES])
@pytest.mark.parametrize("setting", ["num_restarts", "raw_samples"])
def test_every_baseline_refuses_a_maximizer_without_starts(cls: type, setting: str) -> None:
    with pytest.raises(ValueError, match="num_restarts and raw_samples must be >= 1"):
        cls(np.full(2, 0.5), bounds=BOUNDS, lengthscale=0.3, **{setting: 0})


@pytest.mark.parametrize("cls", [EIBO, CRBO, TuRBO, LES])
def test_the_stored_config_is_every_constructor_argument_in_signature_order(cls: type) -> None:
    optimizer = cls(np.full(2, 0.5), bounds=BOUNDS, lengthscale=0.3)
    names = list(inspect.signature(cls).parameters)
    assert list(optimizer.config()) == names
    assert set(GPBaseline.SHARED_ARGUMENTS) <= set(names)


def test_a_subclass_that_passes_too_little_is_told_what_is_missing() -> None:
    class Partial(GPBaseline):
        method = "partial"

        def __init__(self, x0: Any, *, lengthscale: Any) -> None:
            super().__init__(arguments_of(locals()), needs_bounds=False)

        @property
        def theta(self) -> np.ndarray:
            return self.x0

    with pytest.raises(TypeError, match=r"Partial passes no .*'outputscale'"):
        Partial(np.zeros(2), lengthscale=0.3)
