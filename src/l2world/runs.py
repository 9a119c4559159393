"""Runs as their own layer, below training and evaluation: a run directory's config, the
model built from it and its checkpoints. ``train`` writes runs (``train.run.prepare_run``,
``train.loop``); ``eval``, ``report`` and the diagnostics read them through this module alone.

A run directory holds ``config.json`` (the resolved run config, the dataset's spec and identity,
the package version), ``train_envs.json`` (ids of the training environments from the env table
the dataset's manifest names, for seen/unseen evaluation, plus the cart-pole env table),
``ckpt.pt`` (latest checkpoint, written atomically and fsynced), ``metrics.jsonl``,
``tb/`` (TensorBoard) and, with ``keep_every``, ``snapshots/step-NNNNNNN.pt``.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import torch

from l2world.config import diff
from l2world.data.format import read_json
from l2world.data.spec import DataSpec, env_table_of
from l2world.errors import L2WorldError
from l2world.models.base import WorldModel, get_model
# the run config's dataclasses and presets (run_config) sit below training and evaluation
from l2world.run_config import RunConfig, run_config_from_dict


class RunError(L2WorldError):
    """A run directory that cannot be (re)used as asked, or a checkpoint that does not fit."""


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise RunError(f"device {name!r} is not a torch device (use auto, cpu, cuda, cuda:N)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RunError(f"device {name!r} asked for, but torch sees no CUDA device")
    return dev


def manifest_digest(ds_dir: Path) -> str:
    return hashlib.sha256((Path(ds_dir) / "manifest.json").read_bytes()).hexdigest()


def env_ids(ds_dir: Path, manifest: dict) -> list:
    """Identifiers of a dataset's environments, from the env table its manifest names
    (``data.spec.env_table_of``: cart-pole env ids, maze task ids, ...)."""
    return env_table_of(manifest, ds_dir).ids(ds_dir)


def with_defaults(config_cls, saved: dict | None) -> dict | None:
    """A saved model config (a run's config.json, a checkpoint) with the fields added to
    ``config_cls`` since it was saved at their defaults: a new option, off by default, neither
    makes an old run "a different config" nor an old checkpoint unloadable."""
    if saved is None:
        return None
    try:
        return dataclasses.asdict(config_cls(**saved))
    except (TypeError, ValueError, L2WorldError):  # a field gone since, or a refused value
        return saved


def build_model(cfg: RunConfig, spec: DataSpec) -> WorldModel:
    model = get_model(cfg.model_name).build(cfg.model, spec, cfg.runtime.chunk_size)
    set_gsa_backend(model, cfg.runtime.gsa_backend)
    return model


def set_gsa_backend(model: torch.nn.Module, backend: str) -> None:
    """Every GSA layer of ``model`` runs its chunk form on ``backend`` (runtime.gsa_backend)."""
    from l2world.models.gsa import GatedSlotAttention
    for m in model.modules():
        if isinstance(m, GatedSlotAttention):
            m.backend = backend


def gsa_backend_of(cfg: RunConfig, device) -> str:
    """The chunk kernel this run's GSA layers use on ``device`` ("ours" or "fla"); a one-line
    error where runtime.gsa_backend asks for one that cannot run there."""
    from l2world.models.ops.gsa import resolve_backend
    return resolve_backend(cfg.runtime.gsa_backend, device)


def read_checkpoint_file(path: Path) -> dict:
    """The dict a trainer saved at ``path``; anything else (another file, a truncated or
    foreign pickle, a checkpoint without weights) is a one-line RunError."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises pickle, zip, EOF, OS and runtime errors alike
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise RunError(f"{path}: not a readable l2world checkpoint ({first})") from None
    if not isinstance(ckpt, dict) or "model" not in ckpt:
        raise RunError(f"{path}: not an l2world checkpoint (no model weights in it)")
    return ckpt



def load_checkpoint(path: Path, model: WorldModel) -> dict:
    ckpt = read_checkpoint_file(path)
    if ckpt.get("model_name", model.name) != model.name:
        raise RunError(f"{path}: checkpoint of model {ckpt.get('model_name')!r}, not {model.name!r}")
    saved = with_defaults(type(model.cfg), ckpt.get("model_config"))
    if saved != model.config_dict():
        raise RunError(f"{path}: checkpoint of another model config "
                       f"({diff(saved or {}, model.config_dict())})")
    model.load_state_dict(ckpt["model"])
    return ckpt


def load_run(run: str | Path, checkpoint: str | Path | None = None, device: str = "cpu"):
    """(model in eval mode, run meta) of a run directory, from ``ckpt.pt`` or ``checkpoint``."""
    run = Path(run)
    cpath = run / "config.json"
    if not cpath.exists():
        raise RunError(f"{run}: not an l2world run (no config.json)")
    meta = read_json(cpath)
    if "run" not in meta:
        raise RunError(f"{cpath}: a run of an older l2world version; retrain it")
    ckpt = Path(checkpoint) if checkpoint else run / "ckpt.pt"
    if not ckpt.exists():
        raise RunError(f"{ckpt}: no checkpoint (has the run trained yet?)")
    cfg = run_config_from_dict(meta["run"])
    model = build_model(cfg, DataSpec.from_dict(meta["spec"], f"{cpath}: spec"))
    state = load_checkpoint(ckpt, model)
    meta["checkpoint"] = {"path": str(ckpt), "step": int(state.get("step", -1))}
    return model.to(resolve_device(device)).eval(), meta
