"""``l2world train``: AdamW with warm-up and cosine decay, gradient clipping, block recurrence,
atomic checkpoints and exact resume (model, optimizer, schedule, data order, RNG), metrics to
JSONL and TensorBoard. Re-running the same command on the same run dir resumes it."""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from l2world import __version__
from l2world.config import diff, to_dict
from l2world.errors import L2WorldError
from l2world.data.format import ShardedDataset, read_json, write_json_atomic
from l2world.models.world_model import RawWorldModel, next_step_targets
from l2world.train.config import TrainConfig
from l2world.train.data import BatchOrder, gather, to_tensors


class RunError(L2WorldError):
    """A run directory that cannot be (re)used as asked, or a checkpoint that does not fit."""


# Settings that do not change what a run computes: a run may resume with other values.
RUNTIME_KEYS = ("device", "threads", "compile")


def lr_at(cfg: TrainConfig, step: int, total: int) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps))
    return cfg.lr_final + (cfg.lr - cfg.lr_final) * 0.5 * (1 + math.cos(math.pi * progress))


def total_steps(cfg: TrainConfig, n_traj: int) -> int:
    if cfg.max_steps > 0:
        return cfg.max_steps
    return max(1, int(math.ceil(cfg.epochs * n_traj / cfg.batch_size)))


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


def save_atomic(obj, path: Path) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _manifest_digest(ds_dir: Path) -> str:
    return hashlib.sha256((ds_dir / "manifest.json").read_bytes()).hexdigest()


def prepare_run(out: Path, cfg: TrainConfig, ds_dir: Path, ds: ShardedDataset) -> dict:
    """Create the run dir, or check that an existing one is this same run (then it resumes)."""
    meta = {"l2world_version": __version__, "train": to_dict(cfg),
            "model": to_dict(cfg.model_config()),
            "dataset": {"path": str(ds_dir.resolve()), "name": ds.manifest["name"],
                        "kind": ds.manifest["kind"], "manifest_sha256": _manifest_digest(ds_dir)}}
    cpath = out / "config.json"
    if cpath.exists():
        old = read_json(cpath)
        changes = {**{k: v for k, v in diff(old.get("train", {}), meta["train"]).items()
                      if k not in RUNTIME_KEYS},
                   **{f"dataset.{k}": v for k, v in
                      diff(old.get("dataset", {}), meta["dataset"]).items() if k != "path"}}
        if changes:
            raise RunError(f"{out} holds a run with a different config ({changes}); "
                           "use another --out, or the same options to resume it")
        return old
    if out.exists() and any(out.iterdir()):
        raise RunError(f"{out} exists, is not empty and holds no l2world run; use another --out")
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ds_dir / "envs.json", out / "train_envs.json")
    write_json_atomic(cpath, meta)
    return meta


def load_checkpoint(path: Path, model: RawWorldModel) -> dict:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    if ckpt.get("model_config") != model.config_dict():
        raise RunError(f"{path}: checkpoint of another model config "
                       f"({diff(ckpt.get('model_config') or {}, model.config_dict())})")
    model.load_state_dict(ckpt["model"])
    return ckpt


class _StopFlag:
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


def train(cfg: TrainConfig, dataset: str | Path, out: str | Path, progress: bool = True) -> Path:
    ds_dir, out = Path(dataset), Path(out)
    ds = ShardedDataset(ds_dir, kind="cartpole")
    prepare_run(out, cfg, ds_dir, ds)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    device = resolve_device(cfg.device)
    model = RawWorldModel(cfg.model_config()).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    order = BatchOrder(len(ds), cfg.batch_size, cfg.seed)
    window_rng = np.random.default_rng([cfg.seed, 7])
    traj_len = ds.manifest["config"]["traj_len"]
    seq_len = cfg.seq_len or traj_len
    if seq_len > traj_len:
        raise RunError(f"seq_len={seq_len} exceeds the dataset's trajectory length {traj_len}")
    total = total_steps(cfg, len(ds))
    step = 0
    ckpt_path = out / "ckpt.pt"
    if ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path, model)
        opt.load_state_dict(ckpt["optimizer"])
        order.load(ckpt["order"])
        window_rng.bit_generator.state = ckpt["window_rng"]
        torch.set_rng_state(ckpt["torch_rng"])
        step = ckpt["step"]
    fwd = torch.compile(model) if cfg.compile else model

    def checkpoint():
        save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                     "order": order.state(), "window_rng": window_rng.bit_generator.state,
                     "torch_rng": torch.get_rng_state(), "model_config": model.config_dict(),
                     "train_config": to_dict(cfg)}, ckpt_path)

    from torch.utils.tensorboard import SummaryWriter  # slow import; only when training
    writer = SummaryWriter(str(out / "tb"), purge_step=step)
    bar = tqdm(total=total, initial=step, desc=f"train {out.name}", disable=not progress,
               dynamic_ncols=True, unit="step")
    t_last, tokens = time.perf_counter(), 0
    with _StopFlag() as stop, open(out / "metrics.jsonl", "a") as log, bar:
        while step < total and not stop.set:
            idx = order.next()
            starts = (window_rng.integers(0, traj_len - seq_len + 1, len(idx))
                      if seq_len < traj_len else None)
            b = to_tensors(gather(ds, idx, starts, seq_len), device)
            for g in opt.param_groups:
                g["lr"] = lr_at(cfg, step, total)
            loss = _accumulate(fwd, model, b, cfg.segment_len or seq_len)
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            opt.zero_grad(set_to_none=True)
            step += 1
            tokens += idx.size * seq_len
            bar.update(1)
            if step % cfg.log_every == 0 or step == total:
                now = time.perf_counter()
                row = {"step": step, "loss": loss, "lr": opt.param_groups[0]["lr"],
                       "grad_norm": float(grad_norm), "epoch": order.epoch,
                       "tokens_per_s": tokens / max(now - t_last, 1e-9), "time": time.time()}
                t_last, tokens = now, 0
                log.write(json.dumps(row) + "\n")
                log.flush()
                for k in ("loss", "lr", "grad_norm", "tokens_per_s"):
                    writer.add_scalar(f"train/{k}", row[k], step)
                bar.set_postfix(loss=f"{loss:.4g}")
            if step % cfg.ckpt_every == 0 or step == total:
                checkpoint()
            if cfg.keep_every and step % cfg.keep_every == 0:
                (out / "snapshots").mkdir(exist_ok=True)
                shutil.copyfile(ckpt_path, out / "snapshots" / f"step-{step:07d}.pt")
        if stop.set:
            checkpoint()
    writer.close()
    if stop.set:
        raise KeyboardInterrupt(f"stopped at step {step}; checkpoint saved, rerun to resume")
    return out


def _accumulate(fwd, model: RawWorldModel, b: dict, segment: int) -> float:
    """One batch: forward/backward over segments of the window with the recurrent state carried
    (detached) from segment to segment; the loss is the mean over all valid targets."""
    obs, action, reset, term = b["obs"], b["action"], b["reset"], b["terminated"]
    target, valid = next_step_targets(model, obs, term)
    n_valid = valid.sum().clamp_min(1)
    state, total, T = None, 0.0, obs.shape[1]
    for a in range(0, T - 1, segment):
        e = min(a + segment, T - 1)
        pred, state = fwd(obs[:, a:e], action[:, a:e], reset[:, a:e], state)
        err = ((pred - target[:, a:e]) ** 2).mean(-1)
        loss = (err * valid[:, a:e]).sum() / n_valid
        loss.backward()
        total += loss.item()
        state = [tuple(s.detach() for s in layer) for layer in state]
    return total
