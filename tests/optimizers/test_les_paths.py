"""LES's support points without autograd (`simtune.optimizers.les`): the draws are BoTorch's bit
for bit, the path gradient is the paths' autograd gradient, and the support points are those of
BoTorch's `LocalEntropySearch` for the same seed."""

from __future__ import annotations

import pytest
import torch
from botorch.sampling.pathwise import draw_matheron_paths
from botorch.utils.sampling import draw_sobol_normal_samples, manual_seed
from botorch_community.acquisition import LocalEntropySearch

from simtune.models.gp import DerivativeGP
from simtune.models.kernels import DTYPE
from simtune.optimizers.les import (
    SampledPaths,
    _sequence_sampler,
    ascend_paths,
    draw_library_paths,
    sobol_normal_samples,
)


def data_model(d: int, n: int, seed: int = 0) -> DerivativeGP:
    """A GP with ARD lengthscales, outputscale ≠ 1 and mean ≠ 0 on n noisy points in [0, 1]^d."""
    generator = torch.Generator().manual_seed(seed)
    x = torch.rand(n, d, dtype=DTYPE, generator=generator)
    y = torch.sin(3.0 * x.sum(-1)) + 0.1 * torch.randn(n, dtype=DTYPE, generator=generator)
    lengthscale = 0.2 + 0.5 * torch.rand(d, dtype=DTYPE, generator=generator)
    return DerivativeGP(x, y, lengthscale=lengthscale, outputscale=1.7, noise=0.01, mean=0.3)


def unit_box(d: int) -> torch.Tensor:
    return torch.stack([torch.zeros(d, dtype=DTYPE), torch.ones(d, dtype=DTYPE)])


@pytest.mark.parametrize(("n", "d"), [(24, 1024), (512, 4), (512, 52), (1, 3), (2, 5), (33, 7)])
def test_sobol_normal_samples_are_botorchs_bit_for_bit(n: int, d: int) -> None:
    with manual_seed(3):
        expected = draw_sobol_normal_samples(d=d, n=n, dtype=DTYPE)
        after_expected = torch.rand(4)
    with manual_seed(3):
        got = sobol_normal_samples(n, d)
        after_got = torch.rand(4)
    assert torch.equal(got, expected)
    assert torch.equal(after_got, after_expected)  # the same use of the global generator


@pytest.mark.parametrize("n", [0, 7])
def test_drawn_paths_are_draw_matheron_paths_bit_for_bit(n: int) -> None:
    model = data_model(5, n).to_botorch()
    with manual_seed(11), torch.no_grad():
        expected = draw_matheron_paths(model, torch.Size([6]))
        after_expected = torch.rand(4)
    with manual_seed(11):
        got = draw_library_paths(model, 6)
        after_got = torch.rand(4)
    for name in ("prior_paths", "update_paths"):
        assert torch.equal(got[name].weight, expected[name].weight), name
    prior, prior_expected = got["prior_paths"].feature_map, expected["prior_paths"].feature_map
    assert torch.equal(prior.weight, prior_expected.weight)
    assert torch.equal(after_got, after_expected)
    x = torch.rand(6, 3, 5, dtype=DTYPE)
    assert torch.equal(got(x), expected(x))


@pytest.mark.parametrize(("d", "n"), [(4, 0), (4, 9), (20, 30)])
def test_path_values_and_gradients_are_the_library_paths(d: int, n: int) -> None:
    model = data_model(d, n, seed=2).to_botorch()
    with manual_seed(5):
        library = draw_library_paths(model, 7)
    paths = SampledPaths.from_library(library, model)
    x = torch.rand(7, 4, d, dtype=DTYPE)
    with torch.no_grad():
        torch.testing.assert_close(paths.values(x), library(x), rtol=0, atol=1e-11)
    points = torch.rand(7, d, dtype=DTYPE).requires_grad_(True)
    library(points.unsqueeze(-2)).sum().backward()
    expected = points.grad
    got = paths.gradient(points.detach())
    assert expected.abs().max() > 0.1  # a non-trivial gradient
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-10 * float(expected.abs().max()))


def library_arguments(d: int, incumbent: torch.Tensor, **settings) -> dict:
    arguments = {
        "x_incumbent": incumbent,
        "num_path_samples": 12,
        "num_descent_steps": 32,
        "learning_rate": 0.02,
        "bounds": unit_box(d),
        "sequence_subsample_size": 8,
    }
    return arguments | settings


@pytest.mark.parametrize(
    ("d", "n", "settings"),
    [
        (4, 0, {}),
        (4, 12, {}),
        (20, 0, {}),
        (20, 40, {}),
        (4, 12, {"learning_rate": 0.05, "sequence_subsample_size": 40}),  # all points kept
        (4, 12, {"num_descent_steps": 130, "num_path_samples": 4}),  # distance discretization
    ],
)
def test_support_points_are_the_librarys(d: int, n: int, settings: dict) -> None:
    """Oracle: BoTorch's own `LocalEntropySearch`, same model, seed and arguments."""
    gp = data_model(d, n, seed=d + n)
    incumbent = gp.train_X[int(torch.argmax(gp.posterior(gp.train_X).mean))] if n else None
    incumbent = torch.full((d,), 0.4, dtype=DTYPE) if incumbent is None else incumbent
    arguments = library_arguments(d, incumbent, **settings)
    with manual_seed(21):
        library = LocalEntropySearch(gp.to_botorch(), **arguments)
        after_library = torch.rand(4)
    with manual_seed(21):
        sampler = _sequence_sampler()(gp.to_botorch(), **arguments)
        after_sampler = torch.rand(4)
    expected = torch.stack(library.sequence_X_per_path)
    got = torch.stack(sampler.sequence_X_per_path)
    assert got.shape == expected.shape
    assert float((expected - incumbent).abs().max()) > 0.05  # the paths moved
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-8)
    assert torch.equal(after_sampler, after_library)


def test_ascent_stops_with_the_librarys_tolerance_and_stays_in_bounds() -> None:
    """In a box of half-width 0.03 every path reaches the boundary and stops moving: the
    sequences end early (T < P + 1), as the library's do."""
    d, n = 4, 10
    gp = data_model(d, n, seed=4)
    incumbent = gp.train_X[0]
    box = torch.stack([incumbent - 0.03, incumbent + 0.03])
    model = gp.to_botorch()
    with manual_seed(8):
        paths = SampledPaths.from_library(draw_library_paths(model, 6), model)
    sequences = ascend_paths(
        paths, incumbent, steps=64, learning_rate=0.02, bounds=box, convergence_tol=1e-3
    )
    assert sequences.shape[0] == 6 and 3 <= sequences.shape[1] < 65
    assert torch.all((sequences >= box[0]) & (sequences <= box[1]))
    steps = torch.linalg.norm(sequences[:, -1] - sequences[:, -2], dim=-1)
    assert torch.all(steps <= 1e-3)
    arguments = library_arguments(d, incumbent, num_descent_steps=64, bounds=box)
    arguments |= {"num_path_samples": 6, "sequence_subsample_size": None}
    with manual_seed(8):
        library = LocalEntropySearch(model, **arguments)
    torch.testing.assert_close(
        torch.stack(library.sequence_X_per_path), sequences, atol=1e-8, rtol=0
    )


def test_paths_of_another_kernel_are_refused() -> None:
    from botorch.models import SingleTaskGP

    x = torch.rand(5, 2, dtype=DTYPE)
    model = SingleTaskGP(x, x.sum(-1, keepdim=True))  # Matern kernel, outcome transform
    with manual_seed(0), torch.no_grad():
        drawn = draw_matheron_paths(model, torch.Size([2]))
    with pytest.raises(ValueError, match="RBFKernel"):
        SampledPaths.from_library(drawn, model)
