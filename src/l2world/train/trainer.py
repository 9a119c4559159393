"""``l2world train``: any registered world model (``models.base``) on a dataset whose spec fits
it. AdamW with warm-up and cosine decay, gradient clipping, block recurrence, atomic fsynced
checkpoints and exact resume (model, optimizer, step; batches are a pure function of the step),
metrics to JSONL and TensorBoard with data time next to step time, NaN/Inf stops the run
(the loop itself, shared with the VAE and the theory lab: ``train.loop``).
Under torchrun the same command trains data-parallel (``train.distributed``).
Re-running the same command on the same run dir resumes it."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable

import torch
from l2world.data.format import ShardedDataset
from l2world.data.spec import spec_of
from l2world.models.base import WorldModel, get_model
from l2world.models.sequence import detach_state
from l2world.train import distributed as dist
from l2world.run_config import OptimConfig, RunConfig
from l2world.data.batches import to_tensors
from l2world.train.data import BatchLoader
from l2world import locks
from l2world.runs import RunError, build_model, gsa_backend_of, load_checkpoint, resolve_device
from l2world.train.loop import (Stopped, check_finite, restore_rng, rng_states, run_loop,
                                save_atomic)
from l2world.train.run import init_from, prepare_run


def lr_at(cfg: OptimConfig, step: int, total: int) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps))
    return cfg.lr_final + (cfg.lr - cfg.lr_final) * 0.5 * (1 + math.cos(math.pi * progress))


def total_steps(cfg: OptimConfig, n_traj: int) -> int:
    if cfg.max_steps > 0:
        return cfg.max_steps
    return max(1, int(math.ceil(cfg.epochs * n_traj / cfg.batch_size)))


def accumulate(model: WorldModel, b: dict, segment: int) -> tuple[float, dict]:
    """One batch: forward/backward over segments of the window with the recurrent state carried
    (detached) from segment to segment. Segment losses are means over their steps, weighted by
    their share of the window, so the total equals the loss of one whole pass."""
    T = next(v.shape[1] for v in b.values() if isinstance(v, torch.Tensor) and v.ndim >= 2)
    state, total, logs = None, 0.0, {}
    for a in range(0, T - 1, segment):
        e = min(a + segment, T - 1)
        seg = {k: v[:, a:e + 1] if isinstance(v, torch.Tensor) and v.ndim >= 2 else v
               for k, v in b.items()}
        loss, seg_logs, state = model.loss(seg, state)
        w = (e - a) / (T - 1)
        (loss * w).backward()
        total += loss.item() * w
        for k, v in seg_logs.items():
            logs[k] = logs.get(k, 0.0) + float(v) * w
        state = detach_state(state)
    return total, logs


def train(cfg: RunConfig, dataset: str | Path, out: str | Path, progress: bool = True,
          on_step: Callable[[int], None] | None = None) -> Path:
    """Train (or resume) the run in ``out``; ``on_step(step)`` is called after every step
    (tests use it to interrupt at a known step)."""
    ds_dir, out = Path(dataset), Path(out)
    ds = ShardedDataset(ds_dir)
    spec = spec_of(ds.manifest, str(ds_dir / "manifest.json"))
    get_model(cfg.model_name).check_spec(spec, "train")
    ctx = dist.setup(cfg.runtime.device)
    try:
        return _checked_train(cfg, ds, ds_dir, spec, out, ctx, progress, on_step)
    finally:
        ctx.close(clean=False)  # after an error (a no-op after _train's clean close)


def _checked_train(cfg, ds, ds_dir, spec, out, ctx, progress, on_step) -> Path:
    opt_cfg, data_cfg = cfg.optim, cfg.data
    traj_len = int(ds.manifest["config"]["traj_len"])
    seq_len = data_cfg.seq_len or traj_len
    # every check that can refuse the config comes before the run directory is written
    if seq_len > traj_len:
        raise RunError(f"data.seq_len={seq_len} exceeds the dataset's trajectory length {traj_len}")
    if opt_cfg.batch_size % ctx.world_size:
        raise RunError(f"optim.batch_size={opt_cfg.batch_size} is not divisible by the "
                       f"{ctx.world_size} ranks")
    gsa_backend_of(cfg, ctx.device or resolve_device(cfg.runtime.device))
    if ctx.is_main:
        with locks.new_dir_removed_on_error(out):
            locks.acquire(out, "run")
            prepare_run(out, cfg, ds_dir, ds.manifest)
    ctx.barrier()
    try:
        return _train(cfg, ds, ds_dir, spec, out, ctx, traj_len, seq_len, progress, on_step)
    finally:
        if ctx.is_main:
            locks.release(out)


def _train(cfg, ds, ds_dir, spec, out, ctx, traj_len, seq_len, progress, on_step) -> Path:
    opt_cfg, data_cfg = cfg.optim, cfg.data
    if cfg.runtime.threads > 0:
        torch.set_num_threads(cfg.runtime.threads)
    device = ctx.device or resolve_device(cfg.runtime.device)
    backend = gsa_backend_of(cfg, device)  # recorded in every metrics row
    torch.manual_seed(cfg.optim.seed)
    model = build_model(cfg, spec)
    total = total_steps(opt_cfg, len(ds))
    ckpt_path = out / "ckpt.pt"
    step = 0
    ckpt = load_checkpoint(ckpt_path, model) if ckpt_path.exists() else None
    if ckpt is None:
        model.prepare()
        if opt_cfg.init_from:
            info = init_from(model, opt_cfg.init_from)
            if ctx.is_main:
                print(f"initialised {len(info['loaded'])} tensors from {opt_cfg.init_from}"
                      + (f"; kept fresh: {', '.join(info['skipped'])}" if info["skipped"] else ""))
    model.to(device)
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=opt_cfg.lr,
                            weight_decay=opt_cfg.weight_decay)
    if ckpt is not None:
        opt.load_state_dict(ckpt["optimizer"])
        restore_rng(ckpt, device)
        step = ckpt["step"]
    ctx.broadcast_parameters(model)
    if cfg.runtime.compile:
        model.compile()

    def save(path: Path):
        save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                     **rng_states(device), "model_name": model.name,
                     "model_config": model.config_dict(), "run_config": cfg.to_dict()}, path)

    # bf16 autocast where it pays (measured: convolutions 2-4x on GPUs; on this CPU the GSA
    # stack gains nothing, docs/benchmarks.md), so "auto" means CUDA only
    amp = cfg.runtime.autocast == "bf16" or (cfg.runtime.autocast == "auto"
                                              and device.type == "cuda")
    loader = BatchLoader(ds, model.train_keys, opt_cfg.batch_size, seq_len, traj_len,
                         opt_cfg.seed, data_cfg.loader_workers, data_cfg.prefetch,
                         rank=ctx.rank, world=ctx.world_size)
    writer = None
    if ctx.is_main:
        from torch.utils.tensorboard import SummaryWriter  # slow import; only when training
        writer = SummaryWriter(str(out / "tb"), purge_step=step)
    acc = {"tokens": 0, "data_s": 0.0, "step_s": 0.0, "n": 0}
    t_last = time.perf_counter()

    def step_fn(i: int) -> dict:
        nonlocal step, t_last, acc
        t0 = time.perf_counter()
        batch, wait = loader.get(i)  # this rank's rows
        b = to_tensors(batch, device)
        for g in opt.param_groups:
            g["lr"] = lr_at(opt_cfg, i, total)
        with torch.autocast(device.type, torch.bfloat16, enabled=amp):
            loss, logs = accumulate(model, b, data_cfg.segment_len or seq_len)
        loss = ctx.average_gradients(model.trainable_parameters(), loss)
        grad_norm = torch.nn.utils.clip_grad_norm_(model.trainable_parameters(),
                                                   opt_cfg.grad_clip)
        check_finite(out, i, loss, grad_norm)
        opt.step()
        opt.zero_grad(set_to_none=True)
        step = i + 1
        acc["tokens"] += opt_cfg.batch_size * seq_len
        acc["data_s"] += wait
        acc["step_s"] += time.perf_counter() - t0
        acc["n"] += 1
        if not (ctx.is_main and (step % cfg.runtime.log_every == 0 or step == total)):
            return {}
        now = time.perf_counter()
        row = {"loss": loss, "lr": opt.param_groups[0]["lr"],
               "grad_norm": float(grad_norm), "epoch": loader.epoch_of(step),
               "tokens_per_s": acc["tokens"] / max(now - t_last, 1e-9),
               "data_s": acc["data_s"] / acc["n"], "step_s": acc["step_s"] / acc["n"],
               **logs, "gsa_backend": backend, "time": time.time()}
        t_last, acc = now, {"tokens": 0, "data_s": 0.0, "step_s": 0.0, "n": 0}
        for k in ("loss", "lr", "grad_norm", "tokens_per_s", "data_s", "step_s", *logs):
            writer.add_scalar(f"train/{k}", row[k], step)
        return row

    try:
        with loader:
            run_loop(step_fn, save, out, step, total, resumed=ckpt is not None,
                     ckpt_every=cfg.runtime.ckpt_every, keep_every=cfg.runtime.keep_every,
                     ctx=ctx, progress=progress, desc=f"train {out.name}", postfix="loss",
                     on_step=on_step)
    except Stopped:
        ctx.close()  # every rank stopped after the same step: the clean teardown
        raise
    finally:
        if writer is not None:
            writer.close()
    ctx.close()
    return out
