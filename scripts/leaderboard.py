"""Run every estimator on every benchmark task with fixed seeds and publish one table.

    python scripts/leaderboard.py --quick          # WSCC9 tasks only, 20 episodes each
    python scripts/leaderboard.py                  # all systems, 20 episodes each
    python scripts/leaderboard.py --ray            # the same on a local Ray cluster (or --ray ADDRESS)
    python scripts/leaderboard.py --detailed       # the detailed-dynamics board: every estimator model
    python scripts/leaderboard.py --summarize docs/leaderboard-detailed/ne39   # a page's every-cell tables

Writes ``runs/leaderboard/leaderboard.md``, ``leaderboard.csv`` and, beside them,
``leaderboard.png``: the δ and Δω RMSE of every estimator on every task (log scale, 95 %
intervals as error bars), which the markdown shows at its top. The markdown has one table
per metric (rows are estimators, columns tasks): δ and Δω RMSE with their 95 % bootstrap
intervals over episodes (the best δ of each task in bold), the share of reports whose NEES
is in its 95 % band, the Gaussian NLL per report with its interval, the share of diverged
episodes and the µs per episode-step.

With ``--ray`` (or ``--run-dir``, ``--chunk-episodes``) every (task, estimator, seed chunk)
is one unit of `psdse_harness.sweep`, written to ``<out dir>/units/`` as it finishes, so a rerun
resumes; a unit that keeps failing shows as "failed" in its cell, is listed at the end, and
the exit status is 1. The numbers equal those of the plain run with the same batch size.

A board page made of several runs (its parts, ``leaderboard-<i>.csv`` beside its markdown)
gets one table per metric over all their cells with ``--summarize PAGE_DIR``: one row per
column of the parts (task and estimator model), one column per estimator, the parts each row
came from; a cell that two parts hold must be the same in both, or the command fails.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import re
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

from psdse_gym.atomic import atomic_open, write_atomic
from baselines.base import EstimatorError
from psdse_harness.estimators import ESTIMATORS, estimator_applies, resolve_estimators
from psdse_harness.evaluate import evaluate_tasks
from psdse_harness.provenance import provenance
from psdse_harness.results import EvaluationResult
from psdse_harness.sweep import SweepConfig
from psdse_harness.units import SweepError
from psdse_gym.detailed_model import ESTIMATOR_MODELS
from psdse_gym.envs.tasks import DETAILED_SYSTEMS, DETAILED_TASK_NAMES, SYSTEMS, TASKS

#: The estimator models each estimator of the detailed board is limited to (the rest run on all).
#: The EKF-UI needs a model with unknown inputs, which only the detailed envs offer.
DETAILED_ESTIMATOR_MODELS = {"ekf-ui": ("unknown-input",)}
#: The tasks an estimator is limited to: the IMM needs the candidate networks of a task without
#: stage telemetry. It runs one EKF per candidate (16 on Kundur, 75 on the detailed 39-bus system),
#: so it is on no board by default: name it with --estimators where the candidates are few.
ESTIMATOR_TASKS = {"imm": ("UnknownSwitching",)}
#: Faster approximations of a filter on the board (the EKF's averaged Jacobian): on a board when named.
OPT_IN_ESTIMATORS = ("ekf-averaged",)
#: Estimators on the board: every built-in filter except the filterpy references (same numbers
#: as native), the opt-in approximations and those limited to a detailed estimator model or to some tasks. Learned
#: estimators need a checkpoint trained for the task; add them by name.
DEFAULT_ESTIMATORS = tuple(
    name for name, (target, _) in ESTIMATORS.items()
    if not name.endswith("-filterpy") and not target.startswith("baselines.learned")
    and name not in DETAILED_ESTIMATOR_MODELS and name not in ESTIMATOR_TASKS and name not in OPT_IN_ESTIMATORS
)
#: Estimators on the detailed board: the model-based filters that take any model (the tuned-Q,
#: adaptive and decentralized variants are built for the classical swing model), and the EKF with
#: unknown inputs on the model that has them.
DETAILED_ESTIMATORS = ("ekf", "ukf", "ckf", "enkf", "pf", "robust-ukf", "ekf-ui")
#: The particle filter runs on the detailed board's estimator models of at most this many states:
#: its particles cannot cover the 44 to 123 states of the others (on Kundur's exact model, 20
#: episodes: mean NEES 1.5e7 against 52, delta RMSE 3.7x the UKF's, at 16x its time).
PF_MAX_STATES = 20
#: Systems of the detailed board by default: NPCC (382 states on its exact model, its data read
#: from an installed ANDES) runs only when named with --systems.
DETAILED_BOARD_SYSTEMS = ("Kundur", "NewEngland39Detailed")
#: Leaderboard seeds start here (apart from anything a learned model trains on).
LEADERBOARD_SEED = 10_000
#: Episodes per cell: enough for a 95 % interval over episodes to mean something.
MIN_EPISODES = 20
#: A board cell of an estimator whose unit kept failing (None: it does not apply to the task).
FAILED = "failed"


@dataclass
class Args:
    quick: bool = False
    detailed: bool = False
    estimator_models: list[str] = field(default_factory=lambda: list(ESTIMATOR_MODELS))
    systems: list[str] = field(default_factory=list)
    tasks: list[str] = field(default_factory=list)
    estimators: list[str] = field(default_factory=list)
    checkpoint: list[str] = field(default_factory=list)
    allow_other_env: bool = False
    episodes: int = 0
    seed: int = LEADERBOARD_SEED
    out_dir: str = "runs/leaderboard"
    episode_length_s: float = 0.0
    frequency: bool = False
    batch_size: int = 64
    ray: str | None = None
    num_cpus: int = 0
    chunk_episodes: int = 0
    run_dir: str = ""
    retries: int = 2
    summarize: str = ""

    def resolved(self) -> Args:
        """Fill the sizes that depend on ``--quick``."""
        if self.detailed:
            systems = self.systems or (["Kundur"] if self.quick else list(DETAILED_BOARD_SYSTEMS))
            tasks = self.tasks or list(DETAILED_TASK_NAMES)
            estimators = self.estimators or list(DETAILED_ESTIMATORS)
        else:
            systems = self.systems or (["WSCC9"] if self.quick else list(SYSTEMS))
            tasks = self.tasks or list(TASKS)
            estimators = self.estimators or list(DEFAULT_ESTIMATORS)
        episodes = self.episodes or MIN_EPISODES
        return replace(self, systems=systems, tasks=tasks, estimators=estimators, episodes=episodes)

    def columns(self) -> list[tuple[str, str, dict]]:
        """``(board key, env id, extra env kwargs)`` of every column: a task, and on the detailed
        board a task with one estimator model (``"<id> [<model>]"``, ``"<id> [<model>, frequency]"``
        with ``--frequency``)."""
        ids = [TASKS[task].env_id(system) for system in self.systems for task in self.tasks]
        if not self.detailed:
            return [(env_id, env_id, {}) for env_id in ids]
        tag = ", frequency" if self.frequency else ""
        return [(f"{env_id} [{m}{tag}]", env_id, {"estimator_model": m})
                for env_id in ids for m in self.estimator_models]

    def sweep(self) -> SweepConfig | None:
        """The sweep settings, or ``None`` for the plain serial run (no sweep option given)."""
        if self.ray is None and not self.run_dir and not self.chunk_episodes:
            return None
        return SweepConfig(
            ray=self.ray is not None, ray_address=self.ray or None, num_cpus=self.num_cpus or None,
            run_dir=self.run_dir or self.out_dir, chunk_episodes=self.chunk_episodes or None, retries=self.retries,
        )


def parse_args(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help=f"WSCC9 (Kundur) only ({MIN_EPISODES} episodes per task)")
    p.add_argument(
        "--detailed", action="store_true",
        help=f"the detailed-dynamics board: systems {list(DETAILED_BOARD_SYSTEMS)}, tasks {list(DETAILED_TASK_NAMES)}, "
        f"one column per estimator model, estimators {list(DETAILED_ESTIMATORS)}",
    )
    p.add_argument("--estimator-models", nargs="+", default=list(ESTIMATOR_MODELS),
                   help=f"with --detailed: the estimator models, from {list(ESTIMATOR_MODELS)}")
    p.add_argument("--systems", nargs="+", default=[],
                   help=f"systems, from {list(SYSTEMS)} (with --detailed {list(DETAILED_SYSTEMS)})")
    p.add_argument("--tasks", nargs="+", default=[], help=f"tasks, from {list(TASKS)} (default: all of the board)")
    p.add_argument(
        "--estimators", nargs="+", default=[],
        help=f"built-in names {sorted(ESTIMATORS)}, or package.module:Name / path/to/file.py:Name "
        "(a class with from_env(env) or a factory(env)), optionally label=target (default: the board's)",
    )
    p.add_argument(
        "--checkpoint", nargs="+", action="extend", default=[],
        help="NAME=PATH: a learned checkpoint of one's own as estimator NAME (once per env it was trained on)",
    )
    p.add_argument("--allow-other-env", action="store_true", help="run a --checkpoint on envs it was not trained on")
    p.add_argument("--episodes", type=int, default=0, help=f"episodes per task (default {MIN_EPISODES})")
    p.add_argument("--seed", type=int, default=LEADERBOARD_SEED, help="seed of episode 0 of every task")
    p.add_argument("--out-dir", default="runs/leaderboard", help="output folder")
    p.add_argument("--episode-length-s", type=float, default=0.0, help="override the episode length (tests)")
    p.add_argument("--frequency", action="store_true",
                   help="with --detailed: the PMUs report frequency and ROCOF too (env kwarg frequency=True)")
    p.add_argument("--batch-size", type=int, default=64, help="episodes run together in one vector env")
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run the units on Ray: no value starts a local cluster, or a cluster address; needs the ray extra",
    )
    p.add_argument("--num-cpus", type=int, default=0, help="CPUs of a local Ray cluster (0: all)")
    p.add_argument(
        "--chunk-episodes", type=int, default=0, help="episodes per unit, a multiple of --batch-size (0: one batch)"
    )
    p.add_argument("--run-dir", default="", help="folder of the unit files, to resume (default with --ray: --out-dir)")
    p.add_argument("--retries", type=int, default=2, help="times a failing unit is run again before it is reported")
    p.add_argument(
        "--summarize", default="", metavar="PAGE_DIR",
        help="run nothing: write the every-cell tables of the board page in PAGE_DIR from its parts' CSV files",
    )
    return Args(**vars(p.parse_args(argv))).resolved()


def cell(result: EvaluationResult, estimator: str) -> dict[str, float]:
    r = result.estimators[estimator]
    return {
        "delta_rmse_deg": r.rmse_delta_deg,
        "delta_rmse_deg_lo": r.rmse_delta_deg_ci[0],
        "delta_rmse_deg_hi": r.rmse_delta_deg_ci[1],
        "omega_rmse_rad_s": r.rmse_omega_rad_s,
        "omega_rmse_rad_s_lo": r.rmse_omega_rad_s_ci[0],
        "omega_rmse_rad_s_hi": r.rmse_omega_rad_s_ci[1],
        "nees_in_band_pct": 100 * r.nees_in_band_share,
        "nll": r.nll_mean,
        "nll_lo": r.nll_mean_ci[0],
        "nll_hi": r.nll_mean_ci[1],
        "diverged_pct": 100 * r.divergence_rate,
        "us_per_step": r.us_per_episode_step,
    }


#: The tables of the markdown board: title and how a cell reads.
TABLES = (
    ("δ RMSE (deg) [95 % interval]", lambda c: f"{c['delta_rmse_deg']:.3f} [{c['delta_rmse_deg_lo']:.3f}, "
                                               f"{c['delta_rmse_deg_hi']:.3f}]"),
    ("Δω RMSE (rad/s) [95 % interval]", lambda c: f"{c['omega_rmse_rad_s']:.4f} [{c['omega_rmse_rad_s_lo']:.4f}, "
                                                  f"{c['omega_rmse_rad_s_hi']:.4f}]"),
    ("Reports with NEES in the 95 % band (%)", lambda c: f"{c['nees_in_band_pct']:.0f}"),
    ("Gaussian NLL per report (nats; lower is better) [95 % interval]",
     lambda c: f"{c['nll']:.1f} [{c['nll_lo']:.1f}, {c['nll_hi']:.1f}]"),
    ("Diverged episodes (%)", lambda c: f"{c['diverged_pct']:.0f}"),
    ("µs per episode-step (batched; this machine, as measured)", lambda c: f"{c['us_per_step']:.0f}"),
)


def run(args: Args) -> tuple[dict[str, dict[str, dict[str, float]]], dict[str, str]]:
    """``(board, failures)``: ``board[task_id][estimator] = cell metrics`` for every requested
    task and estimator that finished, and unit name -> error for the units that kept failing."""
    systems, tasks = (DETAILED_SYSTEMS, DETAILED_TASK_NAMES) if args.detailed else (SYSTEMS, TASKS)
    unknown = [s for s in args.systems if s not in systems] + [t for t in args.tasks if t not in tasks]
    unknown += [m for m in args.estimator_models if m not in ESTIMATOR_MODELS]
    if unknown:
        raise SystemExit(f"unknown systems/tasks/estimator models{' of the detailed board' * args.detailed}: {unknown}")
    try:
        estimators = resolve_estimators(args.estimators, args.checkpoint, args.allow_other_env)
    except EstimatorError as exc:
        raise SystemExit(f"error: {exc}") from None
    env_kwargs = {"episode_length_s": args.episode_length_s} if args.episode_length_s else {}
    if args.frequency:
        if not args.detailed:
            raise SystemExit("--frequency needs --detailed (the classical envs' PMUs report phasors only)")
        env_kwargs["frequency"] = True
    columns = args.columns()
    # A checkpoint is trained for one env: each column runs the estimators that apply to it, and
    # the columns with the same set and the same extra arguments run as one sweep (so a cluster is kept busy).
    applying = {
        key: {label: f for label, f in estimators.items()
              if estimator_applies(f, env_id, {**env_kwargs, **extra}) and _on_board(label, env_id, extra)}
        for key, env_id, extra in columns
    }
    groups: dict[tuple, list[tuple[str, str]]] = {}
    for key, env_id, extra in columns:
        groups.setdefault((tuple(applying[key]), tuple(sorted(extra.items()))), []).append((key, env_id))
    sweep = args.sweep()
    results: dict[str, EvaluationResult] = {}
    for (labels, extra), members in groups.items():
        chosen = {label: estimators[label] for label in labels}
        batches = [[m] for m in members] if sweep is None else [members]  # plain: one task at a time
        for batch in batches:
            done = evaluate_tasks(
                [env_id for _, env_id in batch], chosen, episodes=args.episodes, seed=args.seed,
                batch_size=args.batch_size, progress=True, sweep=sweep, **env_kwargs, **dict(extra),
            )
            results.update({key: done[env_id] for key, env_id in batch})
    board = {key: {name: cell(results[key], name) for name in estimators if name in results[key].estimators}
             for key, _, _ in columns}
    for key, _, _ in columns:
        for name in estimators:
            if name not in applying[key]:
                board[key][name] = None  # no checkpoint for this task, or not run on this model
            elif name not in board[key]:
                board[key][name] = FAILED  # a unit of it kept failing
        board[key] = {name: board[key][name] for name in estimators}
    failures = {unit: error for r in results.values() for unit, error in r.failures.items()}
    return board, failures


def _on_board(label: str, env_id: str, extra: dict) -> bool:
    """Whether an estimator runs in a column: the particle filter only on small estimator models,
    the EKF-UI only on the model with unknown inputs (`DETAILED_ESTIMATOR_MODELS`), the IMM only on
    the tasks without stage telemetry (`ESTIMATOR_TASKS`)."""
    if label in ESTIMATOR_TASKS and not any(f"-{task}-" in env_id for task in ESTIMATOR_TASKS[label]):
        return False
    if "estimator_model" not in extra:
        return True
    if extra["estimator_model"] not in DETAILED_ESTIMATOR_MODELS.get(label, ESTIMATOR_MODELS):
        return False
    if label != "pf":
        return True
    import gymnasium as gym

    env = gym.make(env_id, episode_length_s=0.1, **extra)
    return env.unwrapped.model.n_states <= PF_MAX_STATES


def to_markdown(
    board: dict[str, dict[str, dict[str, float] | None]], args: Args, command: str, meta: dict[str, str] | None = None
) -> str:
    """The board as markdown; ``meta`` is the `provenance` of the code that ran (taken at the start)."""
    meta = provenance() if meta is None else meta
    tasks = list(board)
    estimators = list(dict.fromkeys(name for row in board.values() for name in row))
    lines = [
        "# psdse-gym detailed-dynamics leaderboard" if args.detailed else "# psdse-gym leaderboard",
        "",
        (
            f"Made by `{command}` at commit `{meta['git_commit']}` (psdse-gym {meta['psdse_gym_version']}, "
            f"numpy {meta['numpy']}, scipy {meta['scipy']}, gymnasium {meta['gymnasium']}, Python {meta['python']}) "
            f"on {meta['date_utc']}; {args.episodes} episodes per task, "
            f"seeds {args.seed}..{args.seed + args.episodes - 1}."
        ),
        "",
        (
            "Intervals are 95 % percentile bootstrap intervals over episodes (episodes, not reports, are "
            "independent); two estimators whose intervals overlap are not shown apart. The best δ RMSE of each "
            "task is in bold."
        ),
        "",
        f"![δ and Δω RMSE of every estimator on every task, 95 % intervals as bars]({PLOT_NAME})",
    ]
    header = "| estimator | " + " | ".join(t.split("/")[-1].replace("-v1", "") for t in tasks) + " |"
    scored = {t: {e: c for e, c in board[t].items() if isinstance(c, dict)} for t in tasks}
    finite = {t: [e for e, c in scored[t].items() if c["delta_rmse_deg"] == c["delta_rmse_deg"]] for t in tasks}
    best = {t: min(finite[t], key=lambda e: scored[t][e]["delta_rmse_deg"]) if finite[t] else None for t in tasks}
    for number, (title, fmt) in enumerate(TABLES):
        lines += ["", f"## {title}", "", header, "|---|" + "---|" * len(tasks)]
        for est in estimators:
            cells = []
            for t in tasks:
                c = board[t].get(est)
                text = FAILED if c == FAILED else "—" if c is None else fmt(c)
                cells.append(f"**{text}**" if number == 0 and est == best[t] else text)
            lines.append(f"| {est} | " + " | ".join(cells) + " |")
    lines += ["", "Tasks:", ""]
    lines += [f"- **{name}**: {TASKS[name].stresses}" for name in args.tasks]
    if args.detailed:
        lines += [
            "", "Estimator models (the column's `[...]`; `psdse_gym.detailed_model`): **exact** the plant's own "
            "models; **two-axis** fourth-order machines with x'_q = x'_d and the plant's controls; **classical** "
            "GENCLS machines, no controls (its angle is E''s, not the rotor's: δ is not scored, `nan`); "
            "**unknown-input** the plant's machines, no exciter or governor model, E_fd and P_m estimated. "
            f"A dash: the particle filter runs on estimator models of at most {PF_MAX_STATES} states, the EKF-UI "
            "on the unknown-input model only, the IMM on UnknownSwitching only.",
        ]
    return "\n".join(lines) + "\n"


def to_csv(board: dict[str, dict[str, dict[str, float]]]) -> str:
    buffer = io.StringIO()
    writer = None
    for task, row in board.items():
        for est, c in row.items():
            if not isinstance(c, dict):
                continue
            record = {"task": task, "estimator": est, **c}
            if writer is None:
                writer = csv.DictWriter(buffer, fieldnames=list(record))
                writer.writeheader()
            writer.writerow(record)
    return buffer.getvalue()


#: The metrics of a CSV cell that two parts holding it must agree on (the time is as measured).
SUMMARY_AGREE = tuple(key for key in (
    "delta_rmse_deg", "delta_rmse_deg_lo", "delta_rmse_deg_hi", "omega_rmse_rad_s", "omega_rmse_rad_s_lo",
    "omega_rmse_rad_s_hi", "nees_in_band_pct", "nll", "nll_lo", "nll_hi", "diverged_pct",
))
#: The markers around a page's every-cell tables (`write_summary` replaces what is between them).
SUMMARY_BEGIN, SUMMARY_END = "<!-- every cell: begin -->", "<!-- every cell: end -->"
#: A part's CSV file beside its page's markdown.
PART_CSV = re.compile(r"leaderboard-(\d+)\.csv")


def read_parts(page_dir: Path) -> dict[str, dict[str, tuple[dict[str, float], list[int]]]]:
    """Every cell of the parts in ``page_dir``: ``{column: {estimator: (cell, [part, ...])}}``.

    A cell held by two parts must agree on `SUMMARY_AGREE` (NaN equals NaN), else `SystemExit`
    names both; the first part's µs per step is kept.
    """
    parts = sorted((int(m.group(1)), path) for path in page_dir.glob("leaderboard-*.csv")
                   if (m := PART_CSV.fullmatch(path.name)))
    if not parts:
        raise SystemExit(f"--summarize {page_dir}: no part CSV files (leaderboard-<i>.csv) there")
    cells: dict[str, dict[str, tuple[dict[str, float], list[int]]]] = {}
    for part, path in parts:
        with path.open(newline="") as f:
            for record in csv.DictReader(f):
                column, name = record.pop("task"), record.pop("estimator")
                cell_ = {key: float(value) for key, value in record.items()}
                held = cells.setdefault(column, {}).get(name)
                if held is None:
                    cells[column][name] = (cell_, [part])
                    continue
                first, where = held
                differ = [k for k in SUMMARY_AGREE
                          if not (first[k] == cell_[k] or (math.isnan(first[k]) and math.isnan(cell_[k])))]
                if differ:
                    raise SystemExit(
                        f"--summarize {page_dir}: {name} on {column} differs between parts {where[0]} and {part} "
                        f"in {differ}: a page's parts must agree where they overlap"
                    )
                where.append(part)
    return cells


def _column_order(column: str) -> tuple:
    """Sort key of a board column ``"<id> [<model>[, frequency]]"``: system, task, model, frequency."""
    env_id, _, tag = column.partition(" [")
    model, _, extra = tag.rstrip("]").partition(", ")
    name = env_id.split("/")[-1]
    task = next((i for i, t in enumerate(DETAILED_TASK_NAMES) if f"-{t}-" in f"-{name}"), len(DETAILED_TASK_NAMES))
    system = name.split("-")[0]
    rank = ESTIMATOR_MODELS.index(model) if model in ESTIMATOR_MODELS else len(ESTIMATOR_MODELS)
    return (system, task, rank, extra, column)


def summary_markdown(cells: dict[str, dict[str, tuple[dict[str, float], list[int]]]], command: str) -> str:
    """The every-cell tables (one per `TABLES` metric) of a page's parts, between `SUMMARY_BEGIN` and `SUMMARY_END`."""
    columns = sorted(cells, key=_column_order)
    seen = list(dict.fromkeys(name for column in columns for name in cells[column]))
    # the built-ins in the registry's order (each variant beside its filter), then the others as met
    estimators = [e for e in ESTIMATORS if e in seen] + [e for e in seen if e not in ESTIMATORS]
    lines = [
        SUMMARY_BEGIN, "", "## Every cell", "",
        f"Written by `{command}` from the CSV files of the parts below: one row per task and estimator model, "
        "the parts it comes from in its last column (a cell two parts hold is the same in both, to the last "
        "digit). A dash: not run there (see the part that holds the row); not scored: the estimator model has no "
        "such state (the classical angle) or the estimator no covariance. The best δ RMSE of each row is in bold.",
    ]
    for number, (title, fmt) in enumerate(TABLES):
        lines += ["", f"### {title}", "", "| task [estimator model] | " + " | ".join(estimators) + " | parts |",
                  "|---|" + "---|" * (len(estimators) + 1)]
        for column in columns:
            row = cells[column]
            finite = [e for e in row if not math.isnan(row[e][0]["delta_rmse_deg"])]
            best = min(finite, key=lambda e: row[e][0]["delta_rmse_deg"]) if finite else None
            texts = []
            for name in estimators:
                text = fmt(row[name][0]) if name in row else "—"
                text = "not scored" if text.startswith("nan") else text  # e.g. the classical model's δ
                texts.append(f"**{text}**" if number == 0 and name == best else text)
            parts = sorted({p for held in row.values() for p in held[1]})
            label = column.split("/")[-1].replace("-v1", "")
            lines.append(f"| {label} | " + " | ".join(texts) + " | " + ", ".join(map(str, parts)) + " |")
    return "\n".join([*lines, "", SUMMARY_END])


def write_summary(page_dir: Path) -> Path:
    """Write the every-cell tables into ``page_dir/leaderboard.md``: in place of the marked ones,
    else before its first part (its first ``Made by`` line). Returns the page's path."""
    page = page_dir / "leaderboard.md"
    if not page.is_file():
        raise SystemExit(f"--summarize {page_dir}: no leaderboard.md there")
    text = page.read_text()
    block = summary_markdown(read_parts(page_dir), f"python scripts/leaderboard.py --summarize {page_dir}")
    if SUMMARY_BEGIN in text:
        head, _, rest = text.partition(SUMMARY_BEGIN)
        _, found, tail = rest.partition(SUMMARY_END)
        if not found:
            raise SystemExit(f"--summarize {page_dir}: {page} has {SUMMARY_BEGIN!r} without {SUMMARY_END!r}")
        text = head + block + tail
    else:
        at = text.find("\nMade by ")
        if at < 0:
            raise SystemExit(f"--summarize {page_dir}: {page} has no part (a 'Made by' line) to put the tables before")
        text = text[: at + 1] + block + "\n\n" + text[at + 1 :]
    write_atomic(page, text)
    return page


#: The board's plot, written beside the markdown (which shows it).
PLOT_NAME = "leaderboard.png"
#: The board's plot: one panel per metric, (cell key, axis label).
PLOT_METRICS = (("delta_rmse_deg", "δ RMSE (deg)"), ("omega_rmse_rad_s", "Δω RMSE (rad/s)"))
#: Width per task on the plot's x axis and the height of each panel, in.
PLOT_TASK_WIDTH_IN, PLOT_PANEL_HEIGHT_IN = 0.42, 2.2
#: Room for the axis labels and the estimators' key, in.
PLOT_MARGIN_WIDTH_IN = 2.6
#: Share of a task's slot the estimators' markers spread over (side by side, so bars do not hide each other).
PLOT_SPREAD = 0.7
#: Resolution of the PNG, dots per inch.
PLOT_DPI = 150
#: Markers of the estimators, in board order; with ten colours, every pair of the first hundred differs.
MARKERS = ("o", "s", "^", "v", "D", "P", "X", "<", ">", "h")


def plot_board(board: dict[str, dict[str, dict[str, float] | str | None]]):
    """The board as a figure: a panel per metric of `PLOT_METRICS` (log scale), tasks on the x axis,
    one marker per estimator at its value with its 95 % interval (``<key>_lo``, ``<key>_hi``) as
    error bars. Cells that are not scored (no checkpoint, failed) are left out.

    Returns a `matplotlib.figure.Figure` (not pyplot's: nothing to close).
    """
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np
    from matplotlib.figure import Figure

    tasks = list(board)
    estimators = list(dict.fromkeys(name for row in board.values() for name in row))
    width = PLOT_MARGIN_WIDTH_IN + PLOT_TASK_WIDTH_IN * max(len(tasks), 4)
    fig = Figure(figsize=(width, PLOT_PANEL_HEIGHT_IN * len(PLOT_METRICS) + 0.6), layout="constrained")
    axes = fig.subplots(len(PLOT_METRICS), 1, sharex=True, squeeze=False)[:, 0]
    offsets = (np.arange(len(estimators)) - (len(estimators) - 1) / 2) * PLOT_SPREAD / max(len(estimators), 1)
    for ax, (key, label) in zip(axes, PLOT_METRICS):
        for j, est in enumerate(estimators):
            where = [i for i, t in enumerate(tasks) if isinstance(board[t].get(est), dict)]
            if not where:
                continue
            cells = [board[tasks[i]][est] for i in where]
            value = np.array([c[key] for c in cells])
            below = np.nan_to_num(value - np.array([c[f"{key}_lo"] for c in cells]), nan=0.0)
            above = np.nan_to_num(np.array([c[f"{key}_hi"] for c in cells]) - value, nan=0.0)
            ax.errorbar(np.array(where) + offsets[j], value, yerr=np.vstack([below, above]),
                        fmt=MARKERS[(j + j // 10) % len(MARKERS)], color=f"C{j % 10}", ms=4, lw=0.8, capsize=1.5,
                        label=est)
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both", lw=0.4)
        for boundary in np.arange(len(tasks) - 1) + 0.5:
            ax.axvline(boundary, color="0.85", lw=0.5)
    axes[-1].set_xticks(range(len(tasks)), [t.split("/")[-1].replace("-v1", "") for t in tasks], rotation=45,
                        ha="right", fontsize=7)
    axes[-1].set_xlim(-0.5, len(tasks) - 0.5)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right upper", fontsize=7, frameon=False,
               title="estimator\n(bars: 95 % interval)", title_fontsize=7)
    return fig


def plot(board: dict[str, dict[str, dict[str, float] | str | None]], path: Path) -> None:
    """Write `plot_board` of ``board`` to ``path`` as a PNG, atomically."""
    fig = plot_board(board)
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=PLOT_DPI)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.summarize:
        page = write_summary(Path(args.summarize))
        print(f"wrote the every-cell tables of {page}")
        return 0
    meta = provenance()  # of the code that runs: the checkout may change during a long run
    try:
        board, failures = run(args)
    except SweepError as exc:  # a bad sweep option, or a run directory of other results
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    command = "python scripts/leaderboard.py " + " ".join(sys.argv[1:] if argv is None else argv)
    markdown = to_markdown(board, args, command.strip(), meta)
    write_atomic(out / "leaderboard.md", markdown)
    write_atomic(out / "leaderboard.csv", to_csv(board))
    plot(board, out / PLOT_NAME)
    print(markdown)
    print(f"wrote {out}/leaderboard.md, .csv and .png")
    if failures:
        print(f"\n{len(failures)} units failed (their cells read 'failed'):", file=sys.stderr)
        for unit, error in sorted(failures.items()):
            print(f"FAILED {unit}: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
