"""``l2world train``: any registered world model (``models.base``) on a dataset whose spec fits
it. AdamW with warm-up and cosine decay, gradient clipping, block recurrence, atomic fsynced
checkpoints and exact resume (model, optimizer, step; batches are a pure function of the step),
metrics to JSONL and TensorBoard with data time next to step time, NaN/Inf stops the run.
Under torchrun the same command trains data-parallel (``train.distributed``).
Re-running the same command on the same run dir resumes it."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Callable

import torch
from tqdm import tqdm

from l2world.data.format import ShardedDataset
from l2world.data.spec import spec_of
from l2world.models.base import WorldModel, get_model
from l2world.models.sequence import detach_state
from l2world.train import distributed as dist
from l2world.train.config import OptimConfig, RunConfig
from l2world.train.data import BatchLoader, to_tensors
from l2world import locks
from l2world.train.run import (RunError, StopFlag, build_model, gsa_backend_of, init_from,
                               load_checkpoint, prepare_run, resolve_device, restore_torch_rng,
                               save_atomic, torch_rng_states)


def lr_at(cfg: OptimConfig, step: int, total: int) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps))
    return cfg.lr_final + (cfg.lr - cfg.lr_final) * 0.5 * (1 + math.cos(math.pi * progress))


def total_steps(cfg: OptimConfig, n_traj: int) -> int:
    if cfg.max_steps > 0:
        return cfg.max_steps
    return max(1, int(math.ceil(cfg.epochs * n_traj / cfg.batch_size)))


def truncate_log(path: Path, step: int) -> None:
    """Keep the metric rows up to ``step`` (a resumed run rewrites the ones after it)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= step:
                keep.append(line)
        except (json.JSONDecodeError, KeyError):
            break  # a torn last line from a kill
    path.write_text("".join(f"{line}\n" for line in keep))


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
    ckpt_path, log_path = out / "ckpt.pt", out / "metrics.jsonl"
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
        restore_torch_rng(ckpt, device)
        step = ckpt["step"]
    if ctx.is_main:
        truncate_log(log_path, step)
    ctx.broadcast_parameters(model)
    if cfg.runtime.compile:
        model.compile()

    def save(path: Path):
        save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                     **torch_rng_states(device), "model_name": model.name,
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
    bar = tqdm(total=total, initial=step, desc=f"train {out.name}", unit="step",
               disable=not (progress and ctx.is_main), dynamic_ncols=True)
    acc = {"tokens": 0, "data_s": 0.0, "step_s": 0.0, "n": 0}
    t_last, stopped = time.perf_counter(), False
    with StopFlag() as stop, loader, open(log_path, "a") if ctx.is_main else _Null() as log, bar:
        while step < total and not (stopped := ctx.any_rank(stop.set)):
            t0 = time.perf_counter()
            batch, wait = loader.get(step)  # this rank's rows
            b = to_tensors(batch, device)
            for g in opt.param_groups:
                g["lr"] = lr_at(opt_cfg, step, total)
            with torch.autocast(device.type, torch.bfloat16, enabled=amp):
                loss, logs = accumulate(model, b, data_cfg.segment_len or seq_len)
            loss = ctx.average_gradients(model.trainable_parameters(), loss)
            grad_norm = torch.nn.utils.clip_grad_norm_(model.trainable_parameters(),
                                                       opt_cfg.grad_clip)
            if not (math.isfinite(loss) and torch.isfinite(grad_norm)):
                raise RunError(f"{out}: loss {loss} / gradient norm {float(grad_norm)} at step "
                               f"{step + 1} is not finite; the run stops (last checkpoint kept)")
            opt.step()
            opt.zero_grad(set_to_none=True)
            step += 1
            acc["tokens"] += opt_cfg.batch_size * seq_len
            acc["data_s"] += wait
            acc["step_s"] += time.perf_counter() - t0
            acc["n"] += 1
            bar.update(1)
            if ctx.is_main and (step % cfg.runtime.log_every == 0 or step == total):
                now = time.perf_counter()
                row = {"step": step, "loss": loss, "lr": opt.param_groups[0]["lr"],
                       "grad_norm": float(grad_norm), "epoch": loader.epoch_of(step),
                       "tokens_per_s": acc["tokens"] / max(now - t_last, 1e-9),
                       "data_s": acc["data_s"] / acc["n"], "step_s": acc["step_s"] / acc["n"],
                       **logs, "gsa_backend": backend, "time": time.time()}
                t_last, acc = now, {"tokens": 0, "data_s": 0.0, "step_s": 0.0, "n": 0}
                log.write(json.dumps(row) + "\n")
                log.flush()
                for k in ("loss", "lr", "grad_norm", "tokens_per_s", "data_s", "step_s", *logs):
                    writer.add_scalar(f"train/{k}", row[k], step)
                bar.set_postfix(loss=f"{loss:.4g}")
            if ctx.is_main:
                if step % cfg.runtime.ckpt_every == 0 or step == total:
                    save(ckpt_path)
                if cfg.runtime.keep_every and step % cfg.runtime.keep_every == 0:
                    (out / "snapshots").mkdir(exist_ok=True)
                    save(out / "snapshots" / f"step-{step:07d}.pt")
            if on_step is not None:
                on_step(step)
        if stopped and ctx.is_main:
            save(ckpt_path)
    if writer is not None:
        writer.close()
    ctx.close()
    if stopped:
        raise KeyboardInterrupt(f"stopped at step {step}; checkpoint saved, rerun to resume")
    return out


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def write(self, _):
        pass

    def flush(self):
        pass
