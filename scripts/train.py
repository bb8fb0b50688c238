"""Train a learned estimator (GRU or KalmanNet-style) on seeded episodes of a psdse-gym env.

    python scripts/train.py --model kalmannet --env psdse_gym/WSCC9-v1 --episodes 512 --epochs 20 --seed 0

Episodes: training seeds from 1,000,000 and validation seeds from 500,000 (the harness's
evaluation seeds 0, 1, ... are never trained on); datasets are cached under
``--cache-dir``. Each epoch is scored on the validation episodes next to the UKF on the
same episodes. Outputs under ``runs/<name>/`` (default name from model, env, episodes and
seed): ``last.pt`` (every epoch, with the optimizer, for ``--resume``), ``best.pt`` (lowest
validation loss), ``log.csv`` and ``loss.png``. ``--export PATH`` also writes the best
checkpoint without the optimizer state (what ships in ``baselines/learned/checkpoints/``).

A run is a function of its arguments: the same command (the seed included) gives the same
weights bit for bit with one torch thread (``--threads 1``, the default), and ``--resume``
after a crash ends where the uninterrupted run would.

Every argument is checked and the env is built once before any episode: a bad argument, a
dataset cache made by another version (pass ``--regenerate-data``) or a checkpoint that
cannot be resumed ends in one line and exit status 2. A damaged cache is regenerated.
"""

from __future__ import annotations

import argparse
import csv
import io
import shlex
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import torch

from baselines.learned.checkpoint import CheckpointError, check_trained_env, load_checkpoint
from baselines.learned.numpy_model import MODEL_GRADIENTS
from psdse_gym.atomic import atomic_open, write_atomic
from psdse_gym.envs.registration import canonical_env_kwargs, registered_kwargs
from psdse_harness import cli
from psdse_harness.cli import UsageError
from psdse_harness.datasets import DatasetError, SeedSplits, cached_dataset
from psdse_harness.progress import progress_bar, write_line
from psdse_harness.training import TrainConfig, Trainer, TrainingError, baseline_validation, save_checkpoint


@dataclass
class Args:
    model: str = field(default="kalmannet", metadata={"help": "which estimator", "choices": ["gru", "kalmannet"]})
    env: str = field(default="psdse_gym/WSCC9-v1", metadata={"help": "registered env id"})
    episodes: int = field(default=256, metadata={"help": "training episodes"})
    epochs: int = field(default=10, metadata={"help": "epochs (total, also when resuming)"})
    seed: int = field(default=0, metadata={"help": "seed of the initialization and the episode order"})
    validation_episodes: int = field(default=32, metadata={"help": "validation episodes"})
    batch_size: int = field(default=32, metadata={"help": "episodes per mini-batch"})
    lr: float = field(default=1e-3, metadata={"help": "initial learning rate (cosine schedule)"})
    hidden_size: int = field(default=0, metadata={"help": "hidden width (0: 128 for gru, 64 for kalmannet)"})
    tbptt_steps: int = field(default=60, metadata={"help": "reports per truncated-BPTT window (kalmannet)"})
    nll_weight: float = field(default=1.0, metadata={"help": "weight of the covariance head's NLL in the loss"})
    model_gradient: str = field(default="none", metadata={
        "help": "kalmannet on a detailed env: back-propagate through the numpy model's f and h with this Jacobian of f",
        "choices": list(MODEL_GRADIENTS)})
    env_kwargs: str = field(default="{}", metadata={"help": "extra env kwargs as JSON, e.g. {\"episode_length_s\": 1}"})
    name: str = field(default="", metadata={"help": "run name (default: model-env-episodes-seed)"})
    out_dir: str = field(default="runs", metadata={"help": "folder of the runs"})
    cache_dir: str = field(default="runs/datasets", metadata={"help": "dataset cache folder ('' for no cache)"})
    threads: int = field(default=1, metadata={"help": "torch CPU threads (1: bit for bit reproducible)"})
    export: str = field(default="", metadata={"help": "also write the best checkpoint (no optimizer) here"})
    resume: bool = field(default=False, metadata={"help": "continue runs/<name>/last.pt"})
    regenerate_data: bool = field(default=False, metadata={"help": "rebuild cached datasets that do not match"})
    no_baseline: bool = field(default=False, metadata={"help": "skip the UKF on the validation episodes"})


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        flag = f"--{f.name.replace('_', '-')}"
        if isinstance(f.default, bool):
            parser.add_argument(flag, action="store_true", help=f.metadata["help"])
        else:
            parser.add_argument(flag, type=type(f.default), default=f.default, help=f.metadata["help"],
                                choices=f.metadata.get("choices"))
    return Args(**vars(parser.parse_args(argv)))


CSV_FIELDS = ["epoch", "lr", "train_loss", "val_loss", "val_rmse_delta_deg", "val_rmse_omega_rad_s", "val_nees_mean",
              "val_nll", "ukf_rmse_delta_deg", "ukf_rmse_omega_rad_s", "train_restarts", "skipped_windows",
              "epoch_seconds"]


def write_log(path: Path, history: list[dict]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(history)
    write_atomic(path, buffer.getvalue())


def plot_losses(path: Path, history: list[dict], title: str) -> None:
    """Write a PNG of the training and validation loss and the validation δ RMSE (deg) per epoch.

    ``history`` holds one dict per epoch (``epoch``, ``train_loss``, ``val_loss``,
    ``val_rmse_delta_deg``, optionally ``ukf_rmse_delta_deg``); the x axis ticks whole epochs.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    epochs = [h["epoch"] for h in history]
    fig, (ax_loss, ax_delta) = plt.subplots(1, 2, figsize=(10, 4))
    ax_loss.plot(epochs, [h["train_loss"] for h in history], "o-", label="train")
    ax_loss.plot(epochs, [h["val_loss"] for h in history], "s-", label="validation")
    ax_loss.set_xlabel("epoch")
    ax_loss.set_ylabel("loss (scaled MSE + NLL)")
    ax_loss.legend()
    ax_delta.plot(epochs, [h["val_rmse_delta_deg"] for h in history], "s-", label="learned")
    ukf = [h.get("ukf_rmse_delta_deg") for h in history]
    if all(u is not None for u in ukf):
        ax_delta.plot(epochs, ukf, "k--", label="UKF")
    ax_delta.set_xlabel("epoch")
    ax_delta.set_ylabel("validation δ RMSE (deg)")
    ax_delta.set_yscale("log")
    ax_delta.legend()
    for ax in (ax_loss, ax_delta):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # epochs are whole numbers
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=90)
    plt.close(fig)


def check_args(args: Args) -> tuple[dict, Path]:
    """Every argument checked before any work: ``(env kwargs, run folder)``, or `UsageError`."""
    for flag, value, low in (("--episodes", args.episodes, 1), ("--epochs", args.epochs, 1),
                             ("--seed", args.seed, 0), ("--validation-episodes", args.validation_episodes, 1),
                             ("--batch-size", args.batch_size, 1), ("--hidden-size", args.hidden_size, 0),
                             ("--tbptt-steps", args.tbptt_steps, 1), ("--threads", args.threads, 1)):
        cli.check_count(flag, value, low)
    cli.check_positive("--lr", args.lr)
    cli.check_env_id(args.env)
    env_kwargs = cli.parse_env_kwargs(args.env_kwargs)
    name = args.name or f"{args.model}-{args.env.split('/')[-1]}-{args.episodes}ep-seed{args.seed}"
    run_dir = cli.check_directory("--out-dir", Path(args.out_dir) / name)
    if args.cache_dir:
        cli.check_directory("--cache-dir", args.cache_dir)
    if args.export and Path(args.export).is_dir():
        raise UsageError(f"--export {args.export!r} is a folder; give the checkpoint's file name")
    last_path = run_dir / "last.pt"
    if last_path.exists() and not args.resume:
        raise UsageError(f"{last_path} exists: pass --resume to continue it, or choose another --name")
    if args.resume and not last_path.exists():
        raise UsageError(f"--resume: no checkpoint at {last_path}")
    cli.build_env(args.env, env_kwargs).close()  # a bad env kwarg fails here, before any episode
    return env_kwargs, run_dir


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    try:
        return run_training(args, argv)
    except (UsageError, DatasetError, CheckpointError, TrainingError) as exc:
        # DatasetError: a cache made by another version (--regenerate-data); CheckpointError:
        # a --resume checkpoint that cannot be continued. One line, as for a bad argument.
        print(f"error: {exc}", file=sys.stderr)
        return cli.USAGE_EXIT_STATUS


def run_training(args: Args, argv: list[str]) -> int:
    """The training run of ``args`` (``argv`` is recorded in the checkpoints)."""
    env_kwargs, run_dir = check_args(args)
    # --- seeding block: the weights' init and the episode order derive from --seed (see Trainer)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)

    name = run_dir.name
    last_path, best_path = run_dir / "last.pt", run_dir / "best.pt"
    splits = SeedSplits.default(args.episodes, args.validation_episodes)
    cache = args.cache_dir or None
    with progress_bar(total=len(splits.train) + len(splits.validation), desc="episodes", unit="ep") as bar:
        train = cached_dataset(args.env, splits.train, cache, env_kwargs, args.regenerate_data, bar)
        validation = cached_dataset(args.env, splits.validation, cache, env_kwargs, args.regenerate_data, bar)

    command = shlex.join(["python", "scripts/train.py", *argv])
    if args.resume:
        ckpt = load_checkpoint(last_path, args.model)
        env_id_kwargs = canonical_env_kwargs({**registered_kwargs(args.env), **env_kwargs})
        check_trained_env(ckpt, args.env, env_id_kwargs, allow_other_env=False, where=f"checkpoint {last_path}")
        trainer = Trainer.from_checkpoint(ckpt, train, validation, where=f"checkpoint {last_path}")
        if trainer.config.epochs != args.epochs:
            trainer.config = TrainConfig(**{**trainer.config.to_dict(), "epochs": args.epochs})
        start_epoch, history = int(ckpt["epoch"]) + 1, list(ckpt["history"])
        training = dict(ckpt["training"])
        training["resumed"] = [*training.get("resumed", []), command]
        print(f"resuming {last_path} after epoch {ckpt['epoch']}")
    else:
        config = TrainConfig(
            model=args.model, env_id=args.env, env_kwargs=env_kwargs, episodes=args.episodes,
            validation_episodes=args.validation_episodes, epochs=args.epochs, seed=args.seed,
            batch_size=args.batch_size, lr=args.lr, hidden_size=args.hidden_size, tbptt_steps=args.tbptt_steps,
            nll_weight=args.nll_weight, model_gradient=args.model_gradient,
        )
        trainer = Trainer(config, train, validation)
        start_epoch, history = 1, []
        training = {"command": command, "train_seeds": [splits.train.start, splits.train.stop],
                    "validation_seeds": [splits.validation.start, splits.validation.stop]}
    if "ukf_validation" not in training and not args.no_baseline:
        training["ukf_validation"] = baseline_validation(args.env, env_kwargs, splits.validation, "ukf")
    ukf = training.get("ukf_validation", {})

    best = min((h["val_loss"] for h in history), default=float("inf"))
    for epoch in range(start_epoch, args.epochs + 1):
        start = time.perf_counter()
        with progress_bar(total=len(train), desc=f"epoch {epoch}/{args.epochs}", unit="ep", leave=False) as bar:
            train_loss = trainer.train_epoch(epoch, bar)
        scores = trainer.validate()
        row = {"epoch": epoch, "lr": trainer.optimizer.param_groups[0]["lr"], "train_loss": train_loss, **scores,
               "ukf_rmse_delta_deg": ukf.get("rmse_delta_deg"), "ukf_rmse_omega_rad_s": ukf.get("rmse_omega_rad_s"),
               "train_restarts": trainer.restarts, "skipped_windows": trainer.skipped_windows,
               "epoch_seconds": time.perf_counter() - start}
        history.append(row)
        payload = trainer.payload(epoch, history, training)
        save_checkpoint(last_path, payload)
        if scores["val_loss"] < best:
            best = scores["val_loss"]
            save_checkpoint(best_path, payload)
        write_log(run_dir / "log.csv", history)
        plot_losses(run_dir / "loss.png", history, name)
        ukf_text = f"  (UKF {ukf['rmse_delta_deg']:.4f} deg, {ukf['rmse_omega_rad_s']:.5f} rad/s)" if ukf else ""
        write_line(f"epoch {epoch}: train {train_loss:.3f}  val {scores['val_loss']:.3f}  "
                   f"δ {scores['val_rmse_delta_deg']:.4f} deg  "
                   f"Δω {scores['val_rmse_omega_rad_s']:.5f} rad/s  NEES {scores['val_nees_mean']:.2f}  "
                   f"NLL {scores['val_nll']:.2f}{ukf_text}  ({row['epoch_seconds']:.0f} s)")

    if args.export:
        best_ckpt = load_checkpoint(best_path if best_path.exists() else last_path, args.model)
        best_ckpt.pop("optimizer", None)
        save_checkpoint(args.export, best_ckpt)
        print(f"exported epoch {best_ckpt['epoch']} to {args.export}")
    print()
    nan = float("nan")
    print(f"{'epoch':>5}  {'val δ (deg)':>11}  {'val Δω (rad/s)':>14}  {'val NEES':>8}  {'val NLL':>8}  "
          f"{'UKF δ (deg)':>11}  {'UKF Δω (rad/s)':>14}")
    for h in history:
        u_d = h.get("ukf_rmse_delta_deg") or nan
        u_w = h.get("ukf_rmse_omega_rad_s") or nan
        print(f"{h['epoch']:>5}  {h['val_rmse_delta_deg']:>11.4f}  {h['val_rmse_omega_rad_s']:>14.5f}  "
              f"{h.get('val_nees_mean', nan):>8.2f}  {h.get('val_nll', nan):>8.2f}  {u_d:>11.4f}  {u_w:>14.5f}")
    print(f"\nwrote {run_dir}/ (last.pt, best.pt, log.csv, loss.png)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
