"""Evaluate estimators on seeded episodes of a psdse-gym env and print a results table.

    python scripts/evaluate.py --env psdse_gym/NewEngland39-Paper-v1 --estimators ekf ukf --episodes 50 --seed 0
    python scripts/evaluate.py --estimators ekf mypkg.mymod:MyEstimator          # your own (importable) estimator
    python scripts/evaluate.py --estimators ekf mine=path/to/file.py:MyEstimator  # ... from a file, labelled
    python scripts/evaluate.py --estimators ukf --checkpoint mygru=runs/gru/best.pt  # your own checkpoint
    python scripts/evaluate.py --episodes 512 --batch-size 32 --ray             # a local Ray cluster
    python scripts/evaluate.py --episodes 512 --batch-size 32 --ray auto        # a running cluster

Writes ``runs/<name>/results.json`` and ``results.csv`` (atomically) with the package
version, git commit, env id and kwargs, and seeds. With ``--ray`` (or ``--run-dir``,
``--chunk-episodes``) the work is split into (estimator, seed-chunk) units, each written to
``<run dir>/units/`` as it finishes; rerunning the same command resumes, and units that
keep failing are listed at the end (exit status 1). The numbers equal those of the plain
run with the same ``--batch-size``.

Every argument is checked, and the env and every estimator are built once, before the first
episode: a bad argument ends in one line and exit status 2. An estimator that fails during
the run is listed (exit status 1) and the others' results are still written.
``--estimators`` takes built-in names and import targets (``package.module:Name`` or
``path/to/file.py:Name``, where ``Name`` is a class with ``from_env(env)`` or a
``factory(env)``; ``label=target`` names it), ``--checkpoint NAME=PATH`` a learned checkpoint
of one's own (see `psdse_harness.estimators`). Bad specs exit with status 2 before anything runs.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path

from baselines.base import EstimatorError
from psdse_harness import cli
from psdse_harness.cli import UsageError
from psdse_harness.estimators import ESTIMATORS, estimator_applies, estimator_factory, resolve_estimators
from psdse_harness.evaluate import evaluate
from psdse_harness.sweep import SweepConfig
from psdse_harness.units import SweepError, spec_digest
from psdse_gym.envs.registration import canonical_env_kwargs


@dataclass
class Args:
    env: str = field(default="psdse_gym/WSCC9-v1", metadata={"help": "registered env id"})
    estimators: list[str] = field(
        default_factory=lambda: ["ekf", "ukf"],
        metadata={
            "help": f"estimators to run: built-in names {sorted(ESTIMATORS)}, or package.module:Name / "
            "path/to/file.py:Name (a class with from_env(env) or a factory(env)), optionally label=target"
        },
    )
    checkpoint: list[str] = field(
        default_factory=list,
        metadata={
            "help": "NAME=PATH: also run the learned checkpoint PATH as estimator NAME (repeatable; a built-in "
            "learned name such as kalmannet runs PATH instead of its shipped checkpoint)",
            "action": "extend",
        },
    )
    allow_other_env: bool = field(
        default=False, metadata={"help": "run a --checkpoint on an env other than the one it was trained on"}
    )
    episodes: int = field(default=20, metadata={"help": "episodes per estimator (episode j is seeded seed + j)"})
    seed: int = field(default=0, metadata={"help": "seed of episode 0"})
    batch_size: int = field(default=64, metadata={"help": "episodes run together in one vector env"})
    name: str = field(
        default="", metadata={"help": "run name (default: env, estimators, episodes, seed, a digest of --env-kwargs)"}
    )
    out_dir: str = field(default="runs", metadata={"help": "folder for run outputs"})
    env_kwargs: str = field(
        default="{}", metadata={"help": "extra env arguments as JSON, e.g. '{\"episode_length_s\": 2.0}'"}
    )
    ray: str | None = field(
        default=None,
        metadata={
            "help": "run the units on Ray: no value starts a local cluster, or give a cluster address ('auto', "
            "'ray://host:10001'); needs the ray extra",
            "nargs": "?",
            "const": "",
            "type": str,
        },
    )
    num_cpus: int = field(default=0, metadata={"help": "CPUs of a local Ray cluster (0: all)"})
    chunk_episodes: int = field(
        default=0, metadata={"help": "episodes per unit, a multiple of --batch-size (0: one batch)"}
    )
    run_dir: str = field(
        default="", metadata={"help": "folder of the unit files, to resume (default with --ray: runs/<name>)"}
    )
    retries: int = field(default=2, metadata={"help": "times a failing unit is run again before it is reported"})
    markdown: bool = field(default=False, metadata={"help": "print the table as Markdown (as the README has it)"})

    def sweep(self, name: str) -> SweepConfig | None:
        """The sweep settings, or ``None`` for the plain serial run (no sweep option given)."""
        if self.ray is None and not self.run_dir and not self.chunk_episodes:
            return None
        return SweepConfig(
            ray=self.ray is not None,
            ray_address=self.ray or None,
            num_cpus=self.num_cpus or None,
            run_dir=self.run_dir or Path(self.out_dir) / name,
            chunk_episodes=self.chunk_episodes or None,
            retries=self.retries,
        )


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        default = f.default_factory() if callable(f.default_factory) else f.default  # type: ignore[misc]
        if isinstance(default, bool):
            kwargs: dict = {"action": "store_true"}
        else:
            kwargs = {"nargs": "+"} if isinstance(default, list) else {"type": type(default)}
        kwargs.update({k: v for k, v in f.metadata.items() if k != "help"})
        parser.add_argument(f"--{f.name.replace('_', '-')}", default=default, help=f.metadata["help"], **kwargs)
    return Args(**vars(parser.parse_args(argv)))


def default_run_name(env_id: str, estimators, episodes: int, seed: int, env_kwargs: dict) -> str:
    """``<env>-<estimators>-<E>ep-seed<S>``, and ``-kw<digest>`` of the env kwargs when there are
    any: runs of the same env with other kwargs get folders of their own."""
    name = f"{env_id.split('/')[-1]}-{'-'.join(estimators)}-{episodes}ep-seed{seed}"
    return f"{name}-kw{spec_digest(canonical_env_kwargs(env_kwargs))}" if env_kwargs else name


def check_args(args: Args) -> tuple[dict, dict, str]:
    """Every argument checked before any work: ``(estimators, env kwargs, run name)``, or `UsageError`."""
    try:
        estimators = resolve_estimators(args.estimators, args.checkpoint, args.allow_other_env)
    except EstimatorError as exc:  # an unknown name, a target that does not import, a bad checkpoint
        raise UsageError(str(exc)) from None
    cli.check_count("--episodes", args.episodes)
    cli.check_count("--seed", args.seed, low=0)
    cli.check_count("--batch-size", args.batch_size)
    cli.check_count("--retries", args.retries, low=0)
    cli.check_count("--num-cpus", args.num_cpus, low=0)
    cli.check_count("--chunk-episodes", args.chunk_episodes, low=0)
    cli.check_env_id(args.env)
    env_kwargs = cli.parse_env_kwargs(args.env_kwargs)
    missing = [label for label, f in estimators.items() if not estimator_applies(f, args.env, env_kwargs)]
    if missing:
        raise UsageError(
            f"no checkpoint of {missing} was trained on {args.env} with these --env-kwargs "
            "(--allow-other-env runs one anyway)"
        )
    name = args.name or default_run_name(args.env, estimators, args.episodes, args.seed, env_kwargs)
    cli.check_directory("--out-dir", Path(args.out_dir) / name)
    if args.run_dir:
        cli.check_directory("--run-dir", args.run_dir)
    if args.ray is not None:
        cli.check_ray()
    return estimators, env_kwargs, name


def preflight(args: Args, estimators: dict, env_kwargs: dict) -> None:
    """Build the env and every estimator once, so a bad kwarg or an estimator that cannot be
    built (a learned one without a checkpoint for this env) fails before the first episode."""
    envs = cli.build_env(args.env, env_kwargs, num_envs=min(args.batch_size, args.episodes))
    try:
        envs.reset(seed=args.seed)
        cli.check_estimators(envs, list(estimators), lambda label: estimators[label] or estimator_factory(label))
    finally:
        envs.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        estimators, env_kwargs, name = check_args(args)
        preflight(args, estimators, env_kwargs)
        sweep = args.sweep(name)
    except (UsageError, SweepError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return cli.USAGE_EXIT_STATUS
    # The plain run goes through the sweep machinery too, serially, with nothing written per
    # unit and no retries: an estimator that fails mid-run is reported (exit status 1) and the
    # finished estimators are still saved, instead of the first error losing them all.
    plain = sweep is None
    try:
        result = evaluate(
            args.env,
            estimators,
            episodes=args.episodes,
            seed=args.seed,
            batch_size=args.batch_size,
            progress=True,
            sweep=SweepConfig(retries=0) if plain else sweep,
            **env_kwargs,
        )
    except SweepError as exc:  # a bad sweep option, or a run directory of other results
        print(f"error: {exc}", file=sys.stderr)
        return cli.USAGE_EXIT_STATUS
    if plain:
        for key in ("sweep", "unit_code_versions"):
            result.provenance.pop(key, None)  # a plain run, as it always was
    json_path, csv_path = result.save(Path(args.out_dir) / name)
    print()
    print(f"{args.env}: {args.episodes} episodes, seeds {args.seed}..{args.seed + args.episodes - 1}")
    if result.estimators:
        print(result.markdown() if args.markdown else result.table())
    print(f"\nwrote {json_path} and {csv_path} (commit {result.provenance['git_commit']})")
    if result.failures:
        print(f"\n{len(result.failures)} units failed (their estimators are left out):", file=sys.stderr)
        for unit, error in sorted(result.failures.items()):
            print(f"FAILED {unit}: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
