"""Run the README's library example verbatim (`scripts/check_foreign_torch.sh`).

The first ```python block of README.md's "Using the library" is executed as written, with
`run_on_robot` and `run_in_simulation` defined here: a noisy quadratic "robot" and a simulator
that is off by a shifted optimum and an offset. Prints the block, what it printed, and checks
that the robot budget was spent and the cost came down.

    python scripts/readme_example.py README.md
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np


def readme_example(readme: Path) -> str:
    text = readme.read_text(encoding="utf-8")
    section = text[text.index("## Using the library") :]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    if match is None:
        raise SystemExit(f"no python block in the 'Using the library' section of {readme}")
    return match.group(1)


def main(readme: str) -> None:
    code = readme_example(Path(readme))
    rng = np.random.default_rng(0)

    def run_on_robot(theta: np.ndarray) -> float:
        return float(np.sum((np.asarray(theta) - 0.3) ** 2) + 0.01 * rng.standard_normal())

    def run_in_simulation(theta: np.ndarray) -> float:
        return float(np.sum((np.asarray(theta) - 0.25) ** 2)) + 0.05

    print("---- README.md, 'Using the library':\n" + code + "----")
    start = time.perf_counter()
    names = {"run_on_robot": run_on_robot, "run_in_simulation": run_in_simulation}
    exec(compile(code, "README.md", "exec"), names)
    result = names["result"]
    real = [e.value for e in result.history if e.source == "real"]
    first = real[0] if real else float("nan")
    cost = float(np.sum((np.asarray(result.theta) - 0.3) ** 2))  # noise-free; 0.36 at x0
    print(
        f"result: {result.n_real} robot and {result.n_sim} simulator evaluations; "
        f"theta {np.round(result.theta, 3).tolist()}; first robot cost {first:.4f}, "
        f"noise-free cost at theta {cost:.4f} (at x0 0.3600); "
        f"{time.perf_counter() - start:.1f} s"
    )
    if result.n_real != 100 or not cost < 4 * 0.3**2:
        raise SystemExit("the example did not spend its budget or did not improve on x0")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "README.md")
