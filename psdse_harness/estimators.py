"""Estimators by name, and the specs a user gives on a command line or to `evaluate`.

Built-in estimators
    `ESTIMATORS` maps each CLI name to ``"module:Class"`` (imported only when asked for, so
    torch is needed only for the learned ones) and the constructor keywords of that
    configuration; `estimator_factory` builds one.

Your own estimators (`resolve_estimators`)
    A spec is one of

    * a built-in name: ``"ekf"``;
    * an import target ``"package.module:Name"`` (``Name`` may be dotted: ``"mod:Class.variant"``)
      or a file ``"path/to/file.py:Name"``, optionally labelled ``"mine=package.module:Name"``;
      ``Name`` is a class or object with ``from_env(env)``, or any callable ``factory(env)``;
      it is labelled by its last name part unless a label is given;
    * in Python, a class with ``from_env`` or a callable (labelled by its ``__name__``), or a
      ``(label, thing)`` pair of a label and any of the above (``None`` for a built-in name);

    and a checkpoint spec ``"NAME=PATH"`` is a learned checkpoint of one's own (any kind the
    training script writes, see `baselines.learned.checkpoint`): it adds the estimator NAME
    (or gives the built-in ``gru`` / ``kalmannet`` another checkpoint). Several checkpoints
    under one NAME are one estimator with a checkpoint per env: each env runs the one trained
    on it (`CheckpointEstimator.applies_to` says where there is one).

    The result is the mapping ``label -> factory`` that `psdse_harness.evaluate.evaluate`
    takes; built-in names map to ``None`` (resolved by name where the unit runs, so their
    results are those of ``evaluate(env_id, ["ekf", ...])`` exactly). Imported and checkpoint
    factories are frozen dataclasses whose repr names their source and a digest of its file,
    so a run directory never resumes a unit computed from another file.

An estimator then follows the protocol of `baselines.base` (``reset(obs, info)``,
``estimate(obs)``, an optional ``covariance``); the documentation's "Writing an estimator"
page has a complete example.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from baselines.base import EstimatorError

#: Forgetting factor of the adaptive-Q filters: Akhlaghi, Zhou & Huang (IEEE PES GM 2017) use 0.3.
ADAPTIVE_Q_FORGETTING = 0.3
#: Process noise std per report (angle rad, speed rad/s) of the tuned-Q filters: the best pair of
#: ``python scripts/tune_process_noise.py`` (EKF, WSCC9-ModelError-v1, 20 validation episodes,
#: ranked by the reward's weighting of angle and speed errors).
TUNED_PROCESS_NOISE_STD = (1e-6, 0.03)

#: Built-in estimators by CLI name: "module:Class" (resolved lazily) and constructor kwargs.
ESTIMATORS: dict[str, tuple[str, dict[str, Any]]] = {
    "ekf": ("baselines.ekf:EKF", {}),
    # F from the Jacobian averaged over the report (one matrix exponential): the real-time EKF of the
    # detailed models and the large grids
    "ekf-averaged": ("baselines.ekf:EKF", {"jacobian": "averaged"}),
    "ukf": ("baselines.ukf:UKF", {}),
    "ukf-symmetric": ("baselines.ukf:UKF", {"sigma_points": "symmetric"}),
    "ckf": ("baselines.ckf:CKF", {}),
    "enkf": ("baselines.enkf:EnKF", {}),
    "pf": ("baselines.pf:PF", {}),
    "pf-bootstrap": (
        "baselines.pf:PF", {"likelihood": "gaussian", "regularization": "roughening", "max_corrections": 1}
    ),  # Gordon et al. (1993) as published
    "robust-ukf": ("baselines.robust_ukf:RobustUKF", {}),
    # unknown inputs re-estimated every report (Ghahremani & Kamwa 2011); needs a model with inputs
    "ekf-ui": ("baselines.ekf_ui:EKFUI", {}),
    # one EKF per candidate network, mixed by their probabilities; needs an UnknownSwitching task
    "imm": ("baselines.imm:IMM", {}),
    # Q estimated from the innovations as the episode runs (Akhlaghi, Zhou & Huang 2017, alpha = 0.3)
    "ekf-adaptive-q": ("baselines.ekf:EKF", {"adaptive_process_noise": ADAPTIVE_Q_FORGETTING}),
    "ukf-adaptive-q": ("baselines.ukf:UKF", {"adaptive_process_noise": ADAPTIVE_Q_FORGETTING}),
    # Q = diag(angle std^2, speed std^2) tuned for model error (scripts/tune_process_noise.py)
    "ekf-tuned-q": ("baselines.ekf:EKF", {"process_noise_std": TUNED_PROCESS_NOISE_STD}),
    "ukf-tuned-q": ("baselines.ukf:UKF", {"process_noise_std": TUNED_PROCESS_NOISE_STD}),
    # one filter per machine on its terminal PMU (baselines.decentralized); needs a PMU at every machine's terminal
    "dekf": ("baselines.decentralized:DEKF", {}),
    "dukf": ("baselines.decentralized:DUKF", {}),
    "dekf-pm": ("baselines.decentralized:DEKF", {"estimate_p_mech": True}),  # P_m estimated: for wrong models
    "dukf-pm": ("baselines.decentralized:DUKF", {"estimate_p_mech": True}),
    # filterpy-backed references (one filterpy object per episode: slow, for checking)
    "ekf-filterpy": ("baselines.filterpy_ref:FilterpyEKF", {}),
    "ukf-filterpy": ("baselines.filterpy_ref:FilterpyUKF", {}),
    # torch (baselines/learned); imported only when asked for, with the checkpoint shipped for the env
    "gru": ("baselines.learned.gru:GRUEstimator", {}),
    "kalmannet": ("baselines.learned.kalmannet:KalmanNetEstimator", {}),
}

EstimatorFactory = Callable[[Any], Any]

#: A label: what names an estimator in tables, result files and unit file names.
LABEL_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


def estimator_factory(name: str) -> EstimatorFactory:
    """A ``factory(env) -> estimator`` for a name in `ESTIMATORS`."""
    if name not in ESTIMATORS:
        raise EstimatorError(f"unknown estimator {name!r}; available: {sorted(ESTIMATORS)}")
    target, kwargs = ESTIMATORS[name]
    klass = import_target(target)
    return lambda env: klass.from_env(env, **kwargs)


# ---------------------------------------------------------------------- imports
def import_target(target: str) -> Any:
    """The object named by ``"package.module:Name"`` or ``"path/to/file.py:Name"`` (``Name`` may be dotted).

    Raises
    ------
    EstimatorError
        If the target is malformed, its module cannot be imported or it has no such name.
    """
    module_name, sep, attribute = target.rpartition(":")
    if not sep or not module_name or not attribute:
        raise EstimatorError(
            f"estimator target {target!r} must read 'package.module:Name' or 'path/to/file.py:Name'"
        )
    module = _import_module(module_name, target)
    obj: Any = module
    for part in attribute.split("."):
        if not hasattr(obj, part):
            raise EstimatorError(f"estimator target {target!r}: {module_name} has no attribute {attribute!r}")
        obj = getattr(obj, part)
    return obj


def _import_module(module_name: str, target: str) -> Any:
    if module_name.endswith(".py"):
        path = Path(module_name).resolve()
        if not path.is_file():
            raise EstimatorError(f"estimator target {target!r}: file {module_name} does not exist")
        key = f"_psdse_user_{hashlib.sha256(str(path).encode()).hexdigest()[:12]}_{path.stem}"
        if key in sys.modules:
            return sys.modules[key]
        spec = importlib.util.spec_from_file_location(key, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module  # dataclasses and pickling look classes up by module name
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[key]
            raise
        return module
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        raise EstimatorError(
            f"estimator target {target!r}: cannot import {module_name} ({exc}); install the package, put its "
            "folder on PYTHONPATH, or give the file: 'path/to/file.py:Name'"
        ) from exc


def _file_digest(path: str | Path | None) -> str:
    """sha256 of a file's bytes (16 hex digits), or ``""`` without a file."""
    if path is None or not Path(path).is_file():
        return ""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def build_estimator(obj: Any, env: Any) -> Any:
    """``obj.from_env(env)`` if it has ``from_env``, else ``obj(env)``."""
    from_env = getattr(obj, "from_env", None)
    return from_env(env) if callable(from_env) else obj(env)


def _check_buildable(obj: Any, where: str) -> None:
    if not callable(getattr(obj, "from_env", None)) and not callable(obj):
        raise EstimatorError(
            f"{where} is a {type(obj).__name__}, neither a class with from_env(env) nor a callable factory(env)"
        )


# ---------------------------------------------------------------------- factories
@dataclass(frozen=True)
class ImportedEstimator:
    """``factory(env)`` of an estimator named by an import target (see `import_target`).

    Attributes
    ----------
    target
        ``"package.module:Name"`` or ``"path/to/file.py:Name"``; imported where the estimator
        is built (a Ray worker imports it too, so the module must be importable there).
    module_digest
        Digest of the module's file when resolved: part of the repr, hence of the spec of a
        sweep's units, so a changed file is never mistaken for finished work.
    """

    target: str
    module_digest: str = ""

    @classmethod
    def resolve(cls, target: str) -> ImportedEstimator:
        """Import ``target`` now (errors surface before anything runs) and record its file's digest."""
        obj = import_target(target)
        _check_buildable(obj, f"estimator target {target!r}")
        module_name, _, attribute = target.rpartition(":")
        if module_name.endswith(".py"):  # absolute, so that it imports from any working directory
            module_name = str(Path(module_name).resolve())
            return cls(f"{module_name}:{attribute}", _file_digest(module_name))
        return cls(target, _file_digest(getattr(sys.modules[module_name], "__file__", None)))

    def __call__(self, env: Any) -> Any:
        return build_estimator(import_target(self.target), env)


@dataclass(frozen=True)
class CheckpointRef:
    """One checkpoint file: the env it was trained on (id, canonical kwargs), its path and its bytes' digest."""

    env_id: str | None
    env_kwargs: dict[str, str]
    path: str
    digest: str


@dataclass(frozen=True)
class CheckpointEstimator:
    """``factory(env)`` of a learned estimator from checkpoint files of one's own.

    Attributes
    ----------
    kind
        The checkpoints' kind (``"gru"``, ``"kalmannet"``): the built-in estimator of that name runs them.
    checkpoints
        One per env it was trained on; `__call__` takes the one of the env's id.
    allow_other_env
        Run a single checkpoint on any env whose model structure fits (see
        `baselines.learned.checkpoint.check_trained_env`).
    """

    kind: str
    checkpoints: tuple[CheckpointRef, ...]
    allow_other_env: bool = False

    @classmethod
    def resolve(cls, name: str, paths: Sequence[str | Path], allow_other_env: bool = False) -> CheckpointEstimator:
        """Read each checkpoint now (torch needed) and check that they are one kind, one per env."""
        try:
            from baselines.learned.checkpoint import load_checkpoint
        except ImportError as exc:
            raise EstimatorError(f"checkpoint {name!r} needs torch ({exc}): pip install -e '.[learn]'") from exc

        refs, kinds = [], set()
        for path in paths:
            ckpt = load_checkpoint(path)
            kinds.add(str(ckpt.get("kind")))
            trained_kwargs = dict(ckpt.get("env_kwargs", {}))
            refs.append(CheckpointRef(ckpt.get("env_id"), trained_kwargs, str(path), _file_digest(path)))
        if len(kinds) != 1:
            raise EstimatorError(f"checkpoints of {name!r} hold different kinds {sorted(kinds)}; give them two names")
        (kind,) = kinds
        if kind not in ESTIMATORS or not ESTIMATORS[kind][0].startswith("baselines.learned."):
            raise EstimatorError(f"checkpoint {paths[0]} holds a {kind!r} model, which no learned estimator runs")
        if name in ESTIMATORS and name != kind:
            raise EstimatorError(
                f"checkpoint {paths[0]} holds a {kind!r} model, but {name!r} is the built-in {ESTIMATORS[name][0]}; "
                "give it a name of its own (NAME=PATH)"
            )
        envs = [(r.env_id, sorted(r.env_kwargs.items())) for r in refs]
        repeated = [e for i, e in enumerate(envs) if e in envs[:i]]
        if repeated:
            raise EstimatorError(
                f"checkpoints of {name!r}: more than one trained on {repeated[0][0]} with kwargs "
                f"{dict(repeated[0][1])}; keep one per env"
            )
        return cls(kind, tuple(refs), bool(allow_other_env))

    def checkpoint_for(self, env_id: str | None, env_kwargs: Mapping[str, str] | None = None) -> CheckpointRef | None:
        """The checkpoint trained on ``env_id`` (and, when given, the canonical ``env_kwargs``,
        `psdse_gym.envs.registration.canonical_env_kwargs`); else the only one trained on the
        same configuration under another id (equal ``env_kwargs``: the same episodes); else,
        with ``allow_other_env``, the only one."""
        for ref in self.checkpoints:
            if ref.env_id == env_id and (env_kwargs is None or ref.env_kwargs == dict(env_kwargs)):
                return ref
        if env_kwargs is not None:
            same = [ref for ref in self.checkpoints if ref.env_kwargs == dict(env_kwargs)]
            if len(same) == 1:
                return same[0]
        if self.allow_other_env and len(self.checkpoints) == 1:
            return self.checkpoints[0]
        return None

    def applies_to(self, env_id: str, env_kwargs: Mapping[str, str] | None = None) -> bool:
        """Whether there is a checkpoint to run on ``env_id`` (with ``env_kwargs``, see `checkpoint_for`)."""
        return self.checkpoint_for(env_id, env_kwargs) is not None

    def __call__(self, env: Any) -> Any:
        from baselines.learned.checkpoint import CheckpointError
        from psdse_gym.envs.registration import env_identity

        env_id, env_kwargs = env_identity(env)
        ref = self.checkpoint_for(env_id, env_kwargs)
        if ref is None:
            trained = [(r.path, r.env_id, r.env_kwargs) for r in self.checkpoints]
            raise CheckpointError(
                f"no {self.kind} checkpoint for {env_id} with kwargs {env_kwargs} among (path, env, kwargs) {trained}; "
                "train one for it, or allow_other_env=True to run a single one anywhere its model structure fits"
            )
        target, kwargs = ESTIMATORS[self.kind]
        return import_target(target).from_env(env, checkpoint=ref.path, allow_other_env=self.allow_other_env, **kwargs)


def estimator_applies(
    factory: EstimatorFactory | None, env_id: str, env_kwargs: Mapping[str, Any] | None = None
) -> bool:
    """Whether ``factory`` (a value of `resolve_estimators`' mapping) has what it needs to run on
    ``env_id`` made with the extra ``env_kwargs`` (``None``: any kwargs): false only for a
    `CheckpointEstimator` with no checkpoint for that env."""
    applies = getattr(factory, "applies_to", None)
    if applies is None:
        return True
    if env_kwargs is None:
        return bool(applies(env_id))
    from psdse_gym.envs.registration import canonical_env_kwargs, registered_kwargs

    return bool(applies(env_id, canonical_env_kwargs({**registered_kwargs(env_id), **dict(env_kwargs)})))


# ---------------------------------------------------------------------- resolution
def parse_checkpoint_specs(specs: Sequence[str]) -> dict[str, list[str]]:
    """``["NAME=PATH", ...]`` as ``{NAME: [PATH, ...]}`` (a NAME may be given once per env)."""
    out: dict[str, list[str]] = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise EstimatorError(f"checkpoint {spec!r} must read NAME=PATH, e.g. mygru=runs/gru/best.pt")
        out.setdefault(_check_label(name, spec), []).append(path)
    return out


def _check_label(label: str, spec: Any) -> str:
    if not isinstance(label, str) or not LABEL_PATTERN.fullmatch(label):
        raise EstimatorError(
            f"estimator label {label!r} (from {spec!r}) must be letters, digits and _ . + - (it names result files)"
        )
    return label


def _resolve_one(spec: Any) -> tuple[str, EstimatorFactory | None]:
    if isinstance(spec, tuple):
        if len(spec) != 2:
            raise EstimatorError(f"estimator {spec!r}: a pair must be (label, estimator)")
        label, thing = spec
        _check_label(label, spec)
        if thing is None:
            if label not in ESTIMATORS:
                raise EstimatorError(f"({label!r}, None) names no built-in estimator; available: {sorted(ESTIMATORS)}")
            return label, None
        if isinstance(thing, str):
            _, factory = _resolve_string(thing)
            return label, factory
        _check_buildable(thing, f"estimator {label!r}")
        return label, _bound_factory(thing)
    if isinstance(spec, str):
        return _resolve_string(spec)
    _check_buildable(spec, f"estimator {spec!r}")
    return _check_label(getattr(spec, "__name__", ""), spec), _bound_factory(spec)


def _bound_factory(thing: Any) -> EstimatorFactory:
    from_env = getattr(thing, "from_env", None)
    return from_env if callable(from_env) else thing


def _resolve_string(spec: str) -> tuple[str, EstimatorFactory | None]:
    if spec in ESTIMATORS:
        return spec, None
    label, sep, target = spec.partition("=")
    if not sep:
        label, target = "", spec
    if ":" not in target:
        raise EstimatorError(
            f"unknown estimator {spec!r}; built-in names are {sorted(ESTIMATORS)}, or give 'package.module:Name' "
            "(a class with from_env or a factory(env)), 'path/to/file.py:Name', or label=target"
        )
    if target in ESTIMATORS:
        return _check_label(label, spec), None
    label = label or target.rpartition(":")[2].rpartition(".")[2]
    return _check_label(label, spec), ImportedEstimator.resolve(target)


def resolve_estimators(
    specs: Sequence[Any] | Mapping[str, Any],
    checkpoints: Sequence[str] | Mapping[str, Sequence[str | Path]] = (),
    allow_other_env: bool = False,
) -> dict[str, EstimatorFactory | None]:
    """``label -> factory`` (``None`` for a built-in name) for `evaluate`; see the module docstring.

    Parameters
    ----------
    specs
        Estimator specs in order, or a mapping ``label -> thing`` (each item a ``(label, thing)`` pair).
    checkpoints
        ``"NAME=PATH"`` strings (as on the command line) or ``{NAME: [PATH, ...]}``: learned
        checkpoints of one's own, added after ``specs`` (or, for a NAME among them that is a
        built-in learned estimator, in its place).
    allow_other_env
        Let a single checkpoint run on envs other than the one it was trained on.

    Raises
    ------
    EstimatorError
        An unknown name, a target that does not import or build, a label used twice, or a bad checkpoint.
    """
    items = list(specs.items()) if isinstance(specs, Mapping) else list(specs)
    out: dict[str, EstimatorFactory | None] = {}
    for spec in items:
        label, factory = _resolve_one(spec)
        if label in out:
            raise EstimatorError(f"estimator label {label!r} is given twice; label one of them (label=target)")
        out[label] = factory
    by_name = parse_checkpoint_specs(checkpoints) if not isinstance(checkpoints, Mapping) else dict(checkpoints)
    for name, paths in by_name.items():
        _check_label(name, f"{name}={paths}")
        if name in out and (out[name] is not None or not ESTIMATORS[name][0].startswith("baselines.learned.")):
            raise EstimatorError(f"checkpoint name {name!r} is already an estimator that is not learned; rename it")
        out[name] = CheckpointEstimator.resolve(name, list(paths), allow_other_env)
    return out
