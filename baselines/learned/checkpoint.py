"""Checkpoint files of the learned estimators: their layout, loading and the checks made on them.

A checkpoint is one ``torch.save`` of a dict of plain types and tensors only, so it loads
with ``torch.load(..., weights_only=True)`` (no pickled code runs)::

    format              CHECKPOINT_FORMAT
    kind                "gru" or "kalmannet"
    psdse_gym_version   the package version it was trained with
    torch_version       informational
    env_id, env_kwargs  the env it was trained on (`psdse_gym.envs.registration.canonical_env_kwargs`)
    network             the network's config (structure of the model + hyperparameters)
    state_dict          weights and normalization buffers
    epoch, history      last finished epoch (1-based) and one dict of metrics per epoch
    training            the training arguments and the command line that made it
    optimizer           (training checkpoints only) the optimizer's state, for --resume

Checkpoints are written atomically by the training harness (`psdse_harness.training`).
`load_checkpoint` refuses, with a `CheckpointError` naming both values, a checkpoint of another format, kind
or psdse_gym version; `LearnedEstimator.from_env` also refuses one trained on another env
configuration (its canonical kwargs) unless ``allow_other_env=True`` (e.g. to score a Clean
model on the model-error task on purpose), and always one whose model structure (machines,
channels, stages, report interval) differs from the env's (`baselines.learned.estimator`).

An env's configuration is its canonical kwargs, not its id: ``psdse_gym/WSCC9-v1`` and
``psdse_gym/WSCC9-Clean-v1`` are registered with the same kwargs, so they are the same
episodes and one checkpoint serves both. Shipped checkpoints live in
``baselines/learned/checkpoints/<EnvName>-<kind>.pt`` (e.g. ``WSCC9-Clean-v1-kalmannet.pt``);
`shipped_checkpoint` finds the one of an env: the file of its name, or else the shipped
checkpoint of that kind trained on the same configuration.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Mapping

import torch

import psdse_gym
from baselines.base import EstimatorError, ModelLike
from psdse_gym.model import ModelStructure

#: Bumped whenever the layout of a checkpoint changes (2: every network has a Gaussian covariance head).
CHECKPOINT_FORMAT = 2
#: Folder of the checkpoints shipped with the package.
CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
#: Learned estimator kinds.
KINDS = ("gru", "kalmannet")


class CheckpointError(EstimatorError):
    """A checkpoint is missing, malformed, or made for another env, version or model."""


def shipped_checkpoint(kind: str, env_id: str | None, env_kwargs: Mapping[str, str] | None = None,
                       directory: str | Path | None = None) -> Path:
    """The shipped checkpoint of ``kind`` for ``env_id``; `CheckpointError` if there is none.

    Parameters
    ----------
    kind
        ``"gru"`` or ``"kalmannet"``.
    env_id
        The env's registered id.
    env_kwargs
        The env's canonical kwargs (`psdse_gym.envs.registration.canonical_env_kwargs`);
        default: those ``env_id`` is registered with.
    directory
        Where to look (default `CHECKPOINT_DIR`).

    Returns
    -------
    Path
        ``<EnvName>-<kind>.pt`` if it exists, else the one checkpoint of ``kind`` in
        ``directory`` trained on the same configuration (equal canonical kwargs, whatever
        the id), e.g. the Clean task's for the plain id of the same system.
    """
    directory = Path(directory) if directory is not None else CHECKPOINT_DIR
    available = sorted(p.name for p in directory.glob("*.pt"))
    if env_id is None:
        raise CheckpointError(
            "this env has no spec (it was not made with gym.make / gym.make_vec), so no shipped checkpoint can "
            f"be matched to it; pass checkpoint=PATH. Shipped: {available}"
        )
    path = directory / f"{env_id.split('/')[-1]}-{kind}.pt"
    if path.exists():
        return path
    if env_kwargs is None:
        env_kwargs = _registered_configuration(env_id)
    same = [p for p in sorted(directory.glob(f"*-{kind}.pt")) if _trained_configuration(p) == dict(env_kwargs)]
    if len(same) == 1:
        return same[0]
    why = f"several ({[p.name for p in same]}) are" if same else "none is"
    raise CheckpointError(
        f"no shipped {kind} checkpoint for {env_id} (looked for {path.name}, and {why} trained on its configuration "
        f"{dict(env_kwargs)}); shipped: {available}. "
        f"Train one with: python scripts/train.py --model {kind} --env {env_id}, then pass checkpoint=PATH"
    )


def _registered_configuration(env_id: str) -> dict[str, str]:
    from psdse_gym.envs.registration import canonical_env_kwargs, registered_kwargs

    try:
        return canonical_env_kwargs(registered_kwargs(env_id))
    except Exception:  # gymnasium raises its own error types for an unknown id
        return {}


def _trained_configuration(path: Path) -> dict[str, str] | None:
    """The canonical env kwargs a checkpoint file was trained on (None if it cannot be read).

    Read once per file version (path, modification time, size): a lookup by configuration
    otherwise loads every shipped file of a kind, weights and all.
    """
    try:
        stat = path.stat()
    except OSError:
        return None
    items = _configuration_items(str(path), stat.st_mtime_ns, stat.st_size)
    return None if items is None else dict(items)


@functools.lru_cache(maxsize=256)
def _configuration_items(path: str, mtime_ns: int, size: int) -> tuple[tuple[str, str], ...] | None:
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # torch raises several types for a corrupt or unsafe file
        return None
    return tuple(dict(ckpt.get("env_kwargs", {})).items()) if isinstance(ckpt, dict) else None


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True`` and check its format, kind and version.

    Raises
    ------
    CheckpointError
        If the file is missing or unreadable, or its format, kind (when ``kind`` is given)
        or psdse_gym version is not this one's.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a directory, not a checkpoint file")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes): an interrupted copy? Train or copy it again")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a corrupt or unsafe file
        reason = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(
            f"checkpoint {path} cannot be read with weights_only=True (truncated, corrupt, or not a "
            f"checkpoint of this package): {reason}"
        ) from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        have = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"checkpoint {path} has format {have!r}; this code reads format {CHECKPOINT_FORMAT}")
    if kind is not None and ckpt.get("kind") != kind:
        raise CheckpointError(f"checkpoint {path} holds a {ckpt.get('kind')!r} model, not a {kind!r} one")
    if ckpt.get("psdse_gym_version") != psdse_gym.__version__:
        raise CheckpointError(
            f"checkpoint {path} was trained with psdse_gym {ckpt.get('psdse_gym_version')!r}, but "
            f"{psdse_gym.__version__!r} is installed; the env may have changed since, so it is refused. "
            f"Retrain it with: {_command(ckpt)}"
        )
    check_layout(ckpt, path)
    return ckpt


#: Entries every checkpoint has, and their types (``optimizer`` only in training checkpoints).
REQUIRED_ENTRIES: dict[str, type | tuple[type, ...]] = {
    "format": int, "kind": str, "psdse_gym_version": str, "env_id": (str, type(None)), "env_kwargs": dict,
    "network": dict, "state_dict": dict, "epoch": int, "history": list, "training": dict,
}


def _command(ckpt: Mapping[str, Any]) -> str:
    training = ckpt.get("training")
    command = training.get("command") if isinstance(training, Mapping) else None
    return command if isinstance(command, str) else "python scripts/train.py ..."


def check_layout(ckpt: Mapping[str, Any], path: str | Path) -> None:
    """`CheckpointError` naming ``path`` and the entry if a checkpoint lacks an entry of the
    layout (module docstring), has one of the wrong type, or holds a weight that is not a tensor."""
    missing = [key for key in REQUIRED_ENTRIES if key not in ckpt]
    if missing:
        raise CheckpointError(
            f"checkpoint {path} lacks {', '.join(repr(k) for k in missing)}; a checkpoint has "
            f"{', '.join(REQUIRED_ENTRIES)}: it was not written by psdse_harness.training (or was edited)"
        )
    for key, kind in REQUIRED_ENTRIES.items():
        if not isinstance(ckpt[key], kind) or isinstance(ckpt[key], bool):
            raise CheckpointError(f"checkpoint {path}: {key!r} is a {type(ckpt[key]).__name__}, not the expected type")
    not_tensors = [k for k, v in ckpt["state_dict"].items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        raise CheckpointError(f"checkpoint {path}: state_dict entries {not_tensors[:5]} are not tensors")
    if "structure" not in ckpt["network"]:
        raise CheckpointError(f"checkpoint {path}: its 'network' config has no 'structure' (the model it fits)")


def check_trained_env(ckpt: Mapping[str, Any], env_id: str | None, env_kwargs: Mapping[str, str], allow_other_env: bool,
              where: str = "checkpoint") -> None:
    """Refuse a checkpoint trained on another env configuration unless ``allow_other_env``.

    The configuration is the canonical kwargs: an id registered with the same kwargs as the
    one trained on (``WSCC9-v1`` for ``WSCC9-Clean-v1``) makes the same episodes and passes.
    """
    if allow_other_env:
        return
    want_id, want_kwargs = ckpt.get("env_id"), dict(ckpt.get("env_kwargs", {}))
    if dict(env_kwargs) != want_kwargs:
        raise CheckpointError(
            f"{where} was trained on {want_id} with kwargs {want_kwargs}, but the env is {env_id} with kwargs "
            f"{dict(env_kwargs)}; pass allow_other_env=True to run it there anyway"
        )


def check_structure(trained: ModelStructure, model: ModelLike, where: str = "checkpoint") -> None:
    """Refuse a network whose model structure is not the env model's (it could not even run)."""
    have = getattr(model, "structure", None)
    if not isinstance(have, ModelStructure):
        raise CheckpointError(
            f"{where}: this env's model, a {type(model).__name__}, has no ModelStructure (the sizes and state "
            "layout a trained network must match), so no learned estimator can run on it"
        )
    if have != trained:
        diff = [
            f"{name}: trained {getattr(trained, name)!r}, env {getattr(have, name)!r}"
            for name in trained.__dataclass_fields__ if getattr(trained, name) != getattr(have, name)
        ]
        raise CheckpointError(f"{where} does not fit this env's model ({'; '.join(diff)})")
