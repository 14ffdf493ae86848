"""`simtune pretrain fancy-gym`: pre-train a BBRL-PPO policy (the fine-tuning start points)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from simtune.cli.common import add_group, add_kind


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `pretrain` subcommand."""
    kinds = add_group(subparsers, "pretrain", "pre-train policies for the experiments")
    parser = add_kind(
        kinds,
        "fancy-gym",
        run,
        help="BBRL-PPO (stable-baselines3 PPO, one step = one episode) on random contexts",
        description=(
            "Pre-train BBRL-PPO on a fancy_gym black-box environment with random contexts and "
            "write DIR/NAME.zip (the SB3 model) and DIR/NAME.json (episodes, seconds and the "
            "deterministic policy's return on 20 held-out contexts). Checkpoints are written "
            "every --checkpoint-every episodes: rerunning continues from the checkpoint up to "
            "--episodes (a different --seed, or --restart, starts over). Episodes are rounded "
            "up to a multiple of PPO's 64 episodes per update. Needs simtune[mujoco]."
        ),
    )
    from simtune.experiments.fancy_gym import ENVS

    parser.add_argument("--env", required=True, choices=list(ENVS), help="environment")
    parser.add_argument("--episodes", type=int, required=True, help="PPO episodes in total")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="PPO and context seed (0)")
    parser.add_argument(
        "--checkpoint-every", type=int, default=512, help="episodes between checkpoints (512)"
    )
    parser.add_argument("--restart", action="store_true", help="ignore an existing checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Train (or continue), then print the pre-trained policy's return."""
    from simtune.tasks.fancy_gym.bbrl import pretrain

    if args.episodes < 1:
        print(f"--episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    result = pretrain(
        args.env,
        args.episodes,
        args.out,
        seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        progress=not args.no_progress,
        restart=args.restart,
    )
    resumed = f" (continued from {result.resumed_from})" if result.resumed_from else ""
    print(
        f"{args.env}: {result.episodes} episodes{resumed}, {result.seconds:.1f} s of training; "
        f"mean-weights return on 20 held-out contexts {result.mean_return:.2f} "
        f"± {result.std_return:.2f} -> {result.checkpoint}"
    )
    return 0
