"""Run directories and checkpoints, shared by training and evaluation.

A run directory holds ``config.json`` (the resolved run config, the dataset's spec and identity,
the package version), ``train_envs.json`` (ids of the training environments from the env table
the dataset's manifest names, for seen/unseen evaluation, plus the cart-pole env table),
``ckpt.pt`` (latest checkpoint, written atomically and fsynced), ``metrics.jsonl``,
``tb/`` (TensorBoard) and, with ``keep_every``, ``snapshots/step-NNNNNNN.pt``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import signal
from pathlib import Path

import torch

from l2world import __version__
from l2world.config import diff
from l2world.data.format import read_json, write_json_atomic
from l2world.data.spec import DataSpec, env_table_of, spec_of
from l2world.errors import L2WorldError
from l2world.models.base import WorldModel, get_model
from l2world.train.config import RUNTIME_KEYS, RunConfig, run_config_from_dict


class RunError(L2WorldError):
    """A run directory that cannot be (re)used as asked, or a checkpoint that does not fit."""


class StopFlag:
    """SIGINT/SIGTERM ask the loop to checkpoint and stop at the end of the current step."""

    def __init__(self):
        self.set = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, *_):
        self.set = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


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


def torch_rng_states(device: torch.device) -> dict:
    """The torch RNG states a checkpoint carries for an exact resume: the CPU generator's and,
    on CUDA, the training device's (masks and noise are drawn there: models/image.py, nwm.py).
    One device, not ``get_rng_state_all()``: a process trains on one device, and under torchrun
    rank 0 would save the other ranks' devices as its own process sees them (never drawn from)."""
    return {"torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state(device) if device.type == "cuda" else None}


def restore_torch_rng(ckpt: dict, device: torch.device) -> None:
    """Undo ``torch_rng_states``; a CPU checkpoint resumed on CUDA keeps the seeded CUDA state."""
    torch.set_rng_state(ckpt["torch_rng"])
    if device.type == "cuda" and ckpt.get("cuda_rng") is not None:
        torch.cuda.set_rng_state(ckpt["cuda_rng"], device)


def save_atomic(obj, path: Path) -> None:
    """torch.save to a temporary name, fsync, rename: a kill leaves the old file or the new."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def manifest_digest(ds_dir: Path) -> str:
    return hashlib.sha256((Path(ds_dir) / "manifest.json").read_bytes()).hexdigest()


def env_ids(ds_dir: Path, manifest: dict) -> list:
    """Identifiers of a dataset's environments, from the env table its manifest names
    (``data.spec.env_table_of``: cart-pole env ids, maze task ids, ...)."""
    return env_table_of(manifest, ds_dir).ids(ds_dir)


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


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


def prepare_run(out: Path, cfg: RunConfig, ds_dir: Path, manifest: dict) -> dict:
    """Create the run dir, or check that an existing one is this same run (then it resumes)."""
    ids = env_ids(ds_dir, manifest)  # a dataset that does not name its envs is refused first
    meta = {"l2world_version": __version__, "run": cfg.to_dict(),
            "spec": spec_of(manifest).to_dict(),
            "dataset": {"path": str(Path(ds_dir).resolve()), "name": manifest["name"],
                        "kind": manifest["kind"], "manifest_sha256": manifest_digest(ds_dir),
                        # the data seed, next to the run's own optim.seed (init, batches)
                        "seed": manifest.get("config", {}).get("seed")}}
    cpath = out / "config.json"
    if cpath.exists():
        old = read_json(cpath)
        if "run" not in old:
            raise RunError(f"{out}: a run of an older l2world version (no sectioned config); "
                           "train into a new --out")
        before = {**old["run"], "model": with_defaults(get_model(old["run"]["model_name"]).Config,
                                                       old["run"]["model"])}
        changes = {k: v for k, v in diff(_flat(before), _flat(meta["run"])).items()
                   if k not in RUNTIME_KEYS}
        changes.update({f"dataset.{k}": v for k, v in
                        diff(old.get("dataset", {}), meta["dataset"]).items() if k != "path"})
        if changes:
            raise RunError(f"{out} holds a run with a different config ({changes}); "
                           "use another --out, or the same options to resume it")
        if old["run"] != meta["run"]:  # runtime keys changed: record the new ones
            old["run"] = meta["run"]
            write_json_atomic(cpath, old)
        return old
    if out.exists() and any(out.iterdir()):
        raise RunError(f"{out} exists, is not empty and holds no l2world run; use another --out")
    out.mkdir(parents=True, exist_ok=True)
    # cart-pole's parameters too: the best-matching error reads them (eval.evaluate)
    table = read_json(ds_dir / "envs.json") if manifest.get("kind") == "cartpole" else {}
    write_json_atomic(out / "train_envs.json", {"ids": ids, **table})
    write_json_atomic(cpath, meta)
    return meta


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


def _source_n_actions(ckpt: Path) -> int | None:
    """n_actions of the run a checkpoint belongs to (RUN/ckpt.pt, RUN/snapshots/*.pt)."""
    for cpath in (ckpt.parent / "config.json", ckpt.parent.parent / "config.json"):
        if cpath.is_file():
            return int(read_json(cpath)["spec"]["n_actions"])
    return None


def init_from(model: WorldModel, path: str | Path) -> dict:
    """Copy the weights of another run (dir or checkpoint file) into ``model`` where names and
    shapes match, except the frozen VAE (``vae.*``): the paper's transfer recipe (a new VAE,
    the transition model initialised from the other domain). A source with another number of
    actions (mazes 17, MiniWorld 3) gets a new action encoder: the [n_actions, D] tables whose
    first dimension is the two action counts are left at their fresh init, and said so; any
    other shape mismatch is an error. Returns {"loaded", "skipped", "reinitialised"}."""
    p = Path(path)
    p = p / "ckpt.pt" if p.is_dir() else p
    if not p.is_file():
        raise RunError(f"optim.init_from: {p} is not a run directory or checkpoint file")
    theirs = read_checkpoint_file(p)["model"]
    ours = model.state_dict()
    n_ours, n_theirs = model.spec.n_actions, _source_n_actions(p)
    take, fresh, clash = {}, [], []
    for k, v in theirs.items():
        if k.startswith("vae.") or k not in ours:
            continue
        if ours[k].shape == v.shape:
            take[k] = v
        elif (v.ndim == 2 and ours[k].shape == (n_ours, v.shape[1])
              and n_theirs not in (None, n_ours) and v.shape[0] == n_theirs):
            fresh.append(k)
        else:
            clash.append(f"{k} {tuple(v.shape)} there, {tuple(ours[k].shape)} here")
    if clash:
        raise RunError(f"optim.init_from: {p} has tensors of other shapes ({'; '.join(clash)}); "
                       "only the action encoder may differ (another number of actions)")
    if not take:
        raise RunError(f"optim.init_from: {p} shares no weights with this model")
    model.load_state_dict(take, strict=False)
    if fresh:
        print(f"init_from: new action encoder ({', '.join(fresh)} reinitialised): {p} has "
              f"{n_theirs} actions, this data {n_ours}")
    return {"loaded": sorted(take), "reinitialised": sorted(fresh),
            "skipped": sorted(set(ours) - set(take) - {k for k in ours if k.startswith("vae.")})}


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
