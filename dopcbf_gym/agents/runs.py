"""Run directories: their files, checkpoints, resume checks and the shipped copies.

A run directory (written by :func:`dopcbf_gym.agents.training.train`) holds ``config.yaml``
(the :class:`~dopcbf_gym.agents.config.TrainConfig`), ``versions.json``,
``training_log.csv``, ``tb/``, ``checkpoints/`` (see :func:`save_checkpoint`) and, when finished, ``model.zip``,
``vecnormalize.pkl`` + ``obs_norm.json`` (normalised observations) and ``train_info.json``.
Every file is written through :mod:`dopcbf_gym.io` (atomically).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import platform
import re
import shutil
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym.agents.config import TrainConfig, algo_class
from dopcbf_gym.io import atomic_save, atomic_write_json, atomic_write_text

RUN_FILES = (
    "config.yaml",
    "versions.json",
    "model.zip",
    "actor.npz",
    "training_log.csv",
    "obs_norm.json",
    "train_info.json",
)
#: what a shipped run keeps: the actor as plain arrays, no pickle (:func:`copy_run_for_shipping`)
SHIPPED_FILES = ("config.yaml", "versions.json", "actor.npz", "training_log.csv", "obs_norm.json", "train_info.json")
_CKPT = re.compile(r"(?:model|vecnormalize|checkpoint)_(\d+)_steps\.(?:zip|pkl|json)")


def package_versions() -> dict[str, str]:
    """Versions of the packages a run depends on (written to ``versions.json``)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("dopcbf_gym", "stable_baselines3", "torch", "gymnasium", "numpy", "scipy", "osqp"):
        try:
            mod = __import__(name)
            out[name] = str(getattr(mod, "__version__", "?"))
        except ImportError:
            out[name] = "not installed"
    return out


def read_config(run_dir: str | os.PathLike) -> dict[str, Any]:
    """The raw ``config.yaml`` of a run directory (``{}`` if there is none)."""
    p = Path(run_dir) / "config.yaml"
    if not p.exists():
        return {}
    import yaml

    with open(p) as fh:
        return dict(yaml.safe_load(fh) or {})


def run_algo(run_dir: str | os.PathLike) -> str:
    """The algorithm a run directory was trained with (``config.yaml``'s ``algo``; ``"ppo"`` if absent)."""
    return str(read_config(run_dir).get("algo", "ppo"))


def run_normalizes(run_dir: str | os.PathLike) -> bool:
    """Whether a run's policy was trained on normalised observations (``config.yaml``'s ``hyperparams.normalize``)."""
    return bool((read_config(run_dir).get("hyperparams") or {}).get("normalize", False))


def run_layer(run_dir: str | os.PathLike, default: str = "none") -> str:
    """The safety layer a run was trained behind (``config.yaml``'s ``layer``; older runs: ``filter``)."""
    cfg = read_config(run_dir)
    return str(cfg.get("layer", default))


def check_new_or_resumable(run_dir: Path, cfg: TrainConfig, resume: bool) -> None:
    """Raise unless ``run_dir`` can take this run: empty, or (``resume``) a run of the same configuration.

    The hyperparameter values are compared; the file's location and the total may change.
    """
    if resume:
        old = run_dir / "config.yaml"
        if not old.exists():
            if not run_dir.exists():
                what = "does not exist"
            elif not any(run_dir.iterdir()):
                what = "is empty"
            else:
                what = "has no config.yaml (not a run directory)"
            raise FileNotFoundError(
                f"--resume: {run_dir} {what}: there is no run to resume; without --resume a new run starts there"
            )
        raw = read_config(run_dir)
        if not raw:
            raise ValueError(f"--resume: {old} is empty: not the configuration of a run")
        prev = TrainConfig.from_dict(raw).to_dict()
        diff = {
            k: (prev.get(k), v)
            for k, v in cfg.to_dict().items()
            if k not in ("timesteps", "hyperparams_file") and prev.get(k) != v
        }
        if diff:
            raise ValueError(f"--resume: configuration differs from {old}: {diff}")
    elif run_dir.exists() and any((run_dir / f).exists() for f in ("config.yaml", "model.zip", "checkpoints")):
        raise FileExistsError(f"{run_dir} already holds a run; pass resume=True (--resume) or another run_dir")


def write_run_header(run_dir: Path, cfg: TrainConfig) -> None:
    """``config.yaml`` and ``versions.json`` (at the start of a run or of a resumed segment)."""
    import yaml

    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    atomic_write_json(run_dir / "versions.json", package_versions())


def write_final_model(run_dir: Path, model: Any, vecnorm: Any, info: dict[str, Any]) -> None:
    """``model.zip``, ``actor.npz`` (the deterministic actor as plain arrays), the normalisation
    (``vecnormalize.pkl``, ``obs_norm.json``) and ``train_info.json``."""
    from dopcbf_gym.agents.policies import ACTOR_FILE, save_actor

    atomic_save(model.save, run_dir / "model.zip", ".zip")
    save_actor(model, run_dir / ACTOR_FILE)
    if vecnorm is not None:
        atomic_save(vecnorm.save, run_dir / "vecnormalize.pkl", ".pkl")
        atomic_write_json(run_dir / "obs_norm.json", obs_norm_dict(vecnorm))
    atomic_write_json(run_dir / "train_info.json", info)


def obs_norm_dict(vecnorm: Any) -> dict[str, Any]:
    """The observation normalisation of a ``VecNormalize`` as plain numbers (``obs_norm.json``)."""
    rms = vecnorm.obs_rms
    return {
        "mean": np.asarray(rms.mean, float).tolist(),
        "var": np.asarray(rms.var, float).tolist(),
        "clip_obs": float(vecnorm.clip_obs),
        "epsilon": float(vecnorm.epsilon),
        "norm_obs": bool(vecnorm.norm_obs),
    }


def load_model(algo: str, path: str | os.PathLike, **kwargs: Any) -> Any:
    """``algo_class(algo).load(path, **kwargs)``, with one clear error for a file that is not a whole model.

    A truncated or overwritten ``model.zip`` otherwise fails deep inside SB3 or torch (an
    ``AssertionError`` "No data found", a ``RuntimeError`` of torch's zip reader, ...).
    **This unpickles code stored in the file**: load only files you made or trust.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no model file {p}")
    cls = algo_class(algo)
    try:
        return cls.load(str(p), device="cpu", **kwargs)
    except (ImportError, MemoryError):
        raise
    except Exception as exc:  # SB3 and torch raise many kinds for a damaged archive
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(
            f"cannot load {p}: not a whole {cls.__name__} model file ({p.stat().st_size} bytes; {detail})"
        ) from exc


# --- checkpoints ------------------------------------------------------------------------------
# checkpoints/model_<n>_steps.zip (+ vecnormalize_<n>_steps.pkl) are SB3's CheckpointCallback names;
# checkpoint_<n>_steps.json, written last, lists both with their sizes and sha256: a checkpoint is
# complete when its manifest is there and its files match it, and is never resumed from otherwise


def _manifest_path(ck: Path, n: int) -> Path:
    return ck / f"checkpoint_{n}_steps.json"


def _file_record(p: Path) -> dict[str, Any]:
    blob = p.read_bytes()
    return {"bytes": len(blob), "sha256": hashlib.sha256(blob).hexdigest()}


def save_checkpoint(model: Any, run_dir: str | os.PathLike, vecnorm: Any = None, keep: int = 3) -> Path:
    """``checkpoints/model_<steps>_steps.zip`` (+ VecNormalize stats) and, last, their manifest; the newest ``keep``
    complete checkpoints are kept, every incomplete one is removed.

    Each file is written atomically and synced to disk before the manifest
    (``checkpoint_<steps>_steps.json``: the files' sizes and sha256) that makes the checkpoint
    complete, so an interruption at any point (Ctrl-C, SIGKILL, a power loss) leaves the
    checkpoint complete or not there (:func:`checkpoints`).
    """
    ck = Path(run_dir) / "checkpoints"
    n = int(model.num_timesteps)
    path = ck / f"model_{n}_steps.zip"
    _manifest_path(ck, n).unlink(missing_ok=True)  # a re-saved step: the old manifest must not vouch for new files
    files = [atomic_save(model.save, path, ".zip", durable=True)]
    if vecnorm is not None:
        files.append(atomic_save(vecnorm.save, ck / f"vecnormalize_{n}_steps.pkl", ".pkl", durable=True))
    manifest = {"steps": n, "files": {p.name: _file_record(p) for p in files}}
    blob = json.dumps(manifest, indent=1, sort_keys=True) + "\n"
    atomic_save(lambda tmp: Path(tmp).write_text(blob), _manifest_path(ck, n), ".json", durable=True)
    complete = [steps for steps, _, problem in checkpoints(run_dir, vecnorm is not None) if problem is None]
    for steps, _, problem in checkpoints(run_dir, vecnorm is not None):
        if problem is not None or steps not in complete[:keep]:
            _remove_checkpoint(ck, steps)
    for tmp in ck.glob(".*_steps.*"):  # the temporary files of saves that were killed
        if tmp.name.startswith((".model_", ".vecnormalize_", ".checkpoint_")):
            tmp.unlink(missing_ok=True)
    return path


def _remove_checkpoint(ck: Path, n: int) -> None:
    _manifest_path(ck, n).unlink(missing_ok=True)  # first: the checkpoint stops being complete
    (ck / f"model_{n}_steps.zip").unlink(missing_ok=True)
    (ck / f"vecnormalize_{n}_steps.pkl").unlink(missing_ok=True)


def _checkpoint_problem(ck: Path, n: int, normalize: bool, before_manifests: bool) -> str | None:
    """Why the checkpoint of ``n`` steps is not complete (None: it is). ``before_manifests``: it is older than
    every checkpoint with a manifest (written by a version without them, whose files are whole if present)."""
    needed = [f"model_{n}_steps.zip"] + ([f"vecnormalize_{n}_steps.pkl"] if normalize else [])
    missing = [name for name in needed if not (ck / name).is_file()]
    if missing:
        return f"no {' or '.join(missing)} (the run stopped while writing the checkpoint)"
    mp = _manifest_path(ck, n)
    if not mp.is_file():
        return None if before_manifests else f"no {mp.name} (the run stopped before writing it, its last file)"
    try:
        listed = json.loads(mp.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"{mp.name} cannot be read ({exc})"
    for name in needed:
        if name not in listed:
            return f"{mp.name} does not list {name}"
    for name, rec in listed.items():
        p = ck / name
        if not p.is_file():
            return f"no {name}"
        if p.stat().st_size != rec.get("bytes"):
            return f"{name} has {p.stat().st_size} bytes, its manifest says {rec.get('bytes')} (truncated or replaced)"
        if _file_record(p)["sha256"] != rec.get("sha256"):
            return f"{name} does not match the sha256 of its manifest (damaged)"
    return None


def checkpoints(run_dir: str | os.PathLike, normalize: bool | None = None) -> list[tuple[int, Path, str | None]]:
    """Every checkpoint of a run directory, newest first: ``(steps, model file, why it is incomplete or None)``.

    ``normalize``: whether a checkpoint needs its VecNormalize statistics (default: the run's
    ``config.yaml``, its ``hyperparams.normalize``).
    """
    ck = Path(run_dir) / "checkpoints"
    if normalize is None:
        normalize = run_normalizes(run_dir)
    steps = {int(m.group(1)) for p in ck.glob("*_steps.*") if (m := _CKPT.fullmatch(p.name))}
    first_manifest = min((n for n in steps if _manifest_path(ck, n).is_file()), default=math.inf)
    return [
        (n, ck / f"model_{n}_steps.zip", _checkpoint_problem(ck, n, normalize, n < first_manifest))
        for n in sorted(steps, reverse=True)
    ]


def latest_checkpoint(run_dir: str | os.PathLike) -> tuple[Path, int] | None:
    """The newest complete checkpoint of a run directory and its step count (None if there is none)."""
    for n, path, problem in checkpoints(run_dir):
        if problem is None:
            return path, n
    return None


def run_complete(run_dir: str | os.PathLike, timesteps: int | None = None) -> bool:
    """Whether ``run_dir`` holds a finished run (``model.zip`` and ``train_info.json``, enough steps)."""
    d = Path(run_dir)
    if not (d / "model.zip").exists() or not (d / "train_info.json").exists():
        return False
    if timesteps is None:
        return True
    with open(d / "train_info.json") as fh:
        return int(json.load(fh)["num_timesteps"]) >= timesteps


def read_training_log(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The columns of a ``training_log.csv`` as float arrays."""
    from dopcbf_gym.agents.callbacks import LOG_COLUMNS

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {c: np.array([float(r[c]) for r in rows]) for c in (rows[0].keys() if rows else LOG_COLUMNS)}


def shipped_policies_dir() -> Path:
    """Where the project's own trained policies live (``dopcbf_gym/data/policies``)."""
    return Path(str(resources.files("dopcbf_gym") / "data" / "policies"))


def copy_run_for_shipping(run_dir: str | os.PathLike, dest: str | os.PathLike) -> Path:
    """Copy what a shipped run keeps (:data:`SHIPPED_FILES`): the deterministic actor as plain arrays
    (``actor.npz``, written from ``model.zip`` if the run has none), its normalisation, configuration and
    training log; no model pickle, checkpoints or TensorBoard. It evaluates exactly as the run; to continue
    training use the run directory."""
    from dopcbf_gym.agents.policies import ACTOR_FILE, save_actor

    src, dst = Path(run_dir), Path(dest)
    dst.mkdir(parents=True, exist_ok=True)
    for name in SHIPPED_FILES:
        if (src / name).exists():
            shutil.copy2(src / name, dst / name)
    if not (dst / ACTOR_FILE).exists():
        import torch

        torch.set_num_threads(1)
        if not save_actor(load_model(run_algo(src), src / "model.zip"), dst / ACTOR_FILE):
            raise ValueError(f"{src}: the policy is not an MLP actor that actor.npz can hold; ship the run itself")
    return dst


__all__ = [
    "RUN_FILES",
    "SHIPPED_FILES",
    "check_new_or_resumable",
    "checkpoints",
    "copy_run_for_shipping",
    "latest_checkpoint",
    "load_model",
    "obs_norm_dict",
    "package_versions",
    "read_config",
    "read_training_log",
    "run_algo",
    "run_complete",
    "run_layer",
    "run_normalizes",
    "save_checkpoint",
    "shipped_policies_dir",
    "write_final_model",
    "write_run_header",
]
