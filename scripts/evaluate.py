"""Evaluate estimators on seeded episodes of a psdse-gym env and print a results table.

    python scripts/evaluate.py --env psdse_gym/NewEngland39-Paper-v0 --estimators ekf ukf --episodes 50 --seed 0

Writes ``runs/<name>/results.json`` and ``results.csv`` (atomically) with the package
version, git commit, env id and kwargs, and seeds.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path

from baselines.evaluate import ESTIMATORS, evaluate


@dataclass
class Args:
    env: str = field(default="psdse_gym/WSCC9-v0", metadata={"help": "registered env id"})
    estimators: list[str] = field(
        default_factory=lambda: ["ekf", "ukf"], metadata={"help": f"estimators to run: {sorted(ESTIMATORS)}"}
    )
    episodes: int = field(default=20, metadata={"help": "episodes per estimator (episode j is seeded seed + j)"})
    seed: int = field(default=0, metadata={"help": "seed of episode 0"})
    batch_size: int = field(default=64, metadata={"help": "episodes run together in one vector env"})
    name: str = field(default="", metadata={"help": "run name (default: from env, estimators, episodes, seed)"})
    out_dir: str = field(default="runs", metadata={"help": "folder for run outputs"})


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        default = f.default_factory() if callable(f.default_factory) else f.default  # type: ignore[misc]
        kwargs = {"nargs": "+"} if isinstance(default, list) else {"type": type(default)}
        parser.add_argument(f"--{f.name.replace('_', '-')}", default=default, help=f.metadata["help"], **kwargs)
    return Args(**vars(parser.parse_args(argv)))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    unknown = [e for e in args.estimators if e not in ESTIMATORS]
    if unknown:
        print(f"unknown estimators {unknown}; available: {sorted(ESTIMATORS)}", file=sys.stderr)
        return 2
    name = args.name or f"{args.env.split('/')[-1]}-{'-'.join(args.estimators)}-{args.episodes}ep-seed{args.seed}"
    result = evaluate(
        args.env, args.estimators, episodes=args.episodes, seed=args.seed, batch_size=args.batch_size, progress=True
    )
    json_path, csv_path = result.save(Path(args.out_dir) / name)
    print()
    print(f"{args.env}: {args.episodes} episodes, seeds {args.seed}..{args.seed + args.episodes - 1}")
    print(result.table())
    print(f"\nwrote {json_path} and {csv_path} (commit {result.provenance['git_commit']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
