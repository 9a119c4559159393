"""``l2world train-vae``: stage 1, the ResNet VAE on frames sampled from a maze frame set.

A run dir holds ``config.json`` (the resolved config, the dataset it trains on), ``ckpt.pt``
(written atomically: temp file, fsync, rename), ``metrics.jsonl`` (train rows every
``log_every`` steps; held-out PSNR every ``eval_every``), ``recon.png`` (held-out originals over
their reconstructions) and, when done, ``summary.json``. Re-running the same command resumes
(model, optimizer, sampler and the global RNGs); SIGINT/SIGTERM checkpoint and exit; a dir holding
something else is refused. The loop itself is the one every trainer shares (``train.loop``).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from l2world import __version__
from l2world.config import diff, to_dict
from l2world.data.format import DatasetError, ShardedDataset, read_json, write_json_atomic
from l2world.data.spec import spec_of
from l2world.models.vae import VAE, frames_to_input, n_params, psnr, vae_loss
from l2world.atomic import atomic_write
from l2world.runs import RunError, manifest_digest, resolve_device
from l2world.train.loop import check_finite, restore_rng, rng_states, run_loop, save_atomic
# lr_at reads only lr, lr_final and warmup_steps, which VAETrainConfig has too
from l2world.train.trainer import lr_at
from l2world.train.vae_config import RUNTIME_KEYS, VAETrainConfig


class VAERunError(RunError):
    """A train-vae run dir that cannot be (re)used as asked, or a run that diverged."""


class FrameSource:
    """Frames of an image dataset, split by whole trajectories into training and held-out.

    Reads lazily from the memory-mapped shards: ``sample`` touches only the frames it returns.
    """

    def __init__(self, ds: ShardedDataset, holdout_frac: float, eval_frames: int, seed: int):
        self.ds = ds
        self.spec = spec_of(ds.manifest, str(ds.root / "manifest.json"))
        if self.spec.obs_kind != "image":
            raise DatasetError(f"{ds.root}: holds {self.spec.obs_kind!r} observations; "
                               "train-vae needs an image frame set")
        self.key = self.spec.obs_key
        n = len(ds)
        if n < 2:
            raise DatasetError(f"{ds.root}: {n} trajectory; train-vae holds out whole "
                               "trajectories and needs at least 2")
        order = np.random.default_rng([seed, 11]).permutation(n)
        n_hold = min(n - 1, max(1, round(n * holdout_frac)))
        self.holdout, self.train = np.sort(order[:n_hold]), np.sort(order[n_hold:])
        self.traj_len = int(ds.shards[0].arrays[self.key].shape[1])
        rng = np.random.default_rng([seed, 12])
        self.eval_frames = self.read(rng.choice(self.holdout, eval_frames),
                                     rng.integers(0, self.traj_len, eval_frames))

    @property
    def resolution(self) -> int:
        return int(self.spec.obs_shape[0])

    def read(self, traj: np.ndarray, t: np.ndarray) -> np.ndarray:
        """uint8 [n, H, W, 3]: frame t[i] of trajectory traj[i]."""
        out = []
        for i, ti in zip(traj, t):
            shard, j = self.ds.locate(int(i))
            out.append(np.asarray(shard.arrays[self.key][j, int(ti)]))
        return np.stack(out)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n training frames drawn uniformly (every trajectory has the same length)."""
        return self.read(rng.choice(self.train, n), rng.integers(0, self.traj_len, n))


def kl_weight_at(cfg: VAETrainConfig, step: int) -> float:
    if cfg.kl_warmup_steps == 0:
        return cfg.kl_weight
    return cfg.kl_weight * min(1.0, step / cfg.kl_warmup_steps)


def total_steps(cfg: VAETrainConfig, n_train_frames: int) -> int:
    if cfg.max_steps > 0:
        return cfg.max_steps
    return max(1, math.ceil(cfg.epochs * n_train_frames / cfg.batch_size))


def prepare_run(out: Path, cfg: VAETrainConfig, ds: ShardedDataset) -> dict:
    """Create the run dir, or check that an existing one is this same run (then it resumes)."""
    digest = manifest_digest(ds.root)
    meta = {"l2world_version": __version__, "stage": "train-vae", "train_vae": to_dict(cfg),
            "model": cfg.model_config().to_dict(),
            "dataset": {"path": str(ds.root.resolve()), "name": ds.manifest.get("name"),
                        "kind": ds.manifest.get("kind"), "manifest_sha256": digest}}
    meta["train_vae"]["channels"] = list(cfg.channels)
    cpath = out / "config.json"
    if cpath.exists():
        old = read_json(cpath)
        if old.get("stage") != "train-vae":
            raise VAERunError(f"{out} holds a run of another stage; use another --out")
        changes = {**{k: v for k, v in diff(old.get("train_vae", {}), meta["train_vae"]).items()
                      if k not in RUNTIME_KEYS},
                   **{f"dataset.{k}": v for k, v in
                      diff(old.get("dataset", {}), meta["dataset"]).items() if k != "path"}}
        if changes:
            raise VAERunError(f"{out} holds a train-vae run with a different config ({changes}); "
                              "use another --out, or the same options to resume it")
        write_json_atomic(cpath, {**old, "train_vae": meta["train_vae"]})  # runtime keys
        return old
    if out.exists() and any(out.iterdir()):
        raise VAERunError(f"{out} exists, is not empty and holds no train-vae run; "
                          "use another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(cpath, meta)
    return meta


def _to_input(frames: np.ndarray, device: torch.device, channels_last: bool) -> torch.Tensor:
    x = frames_to_input(torch.from_numpy(frames).to(device))
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x


@torch.no_grad()
def evaluate_recon(vae: VAE, frames: np.ndarray, cfg: VAETrainConfig, device: torch.device,
                   batch: int = 256) -> tuple[float, torch.Tensor]:
    """(mean PSNR over frames, reconstructions [n, 3, H, W]) of uint8 frames [n, H, W, 3]
    decoded from their means (no sampling)."""
    was = vae.training
    vae.eval()
    scores, recons = [], []
    for a in range(0, len(frames), batch):
        x = _to_input(frames[a:a + batch], device, cfg.channels_last)
        with torch.autocast(device.type, torch.bfloat16, enabled=cfg.bf16):
            recon = vae.decode(vae.encode(x)[0])
        scores.append(psnr(recon, x).cpu())
        recons.append(recon.float().cpu())
    vae.train(was)
    return float(torch.cat(scores).mean()), torch.cat(recons)


def save_grid(path: Path, originals: np.ndarray, recons: torch.Tensor) -> None:
    """PNG: originals (uint8 [n, H, W, 3]) in the top row, reconstructions below."""
    from PIL import Image
    rec = (recons.clamp(0, 1).permute(0, 2, 3, 1).numpy() * 255 + 0.5).astype(np.uint8)
    grid = np.concatenate([np.concatenate(list(originals), 1), np.concatenate(list(rec), 1)], 0)
    scale = max(1, 128 // originals.shape[1])  # small frames are enlarged to be seen
    img = Image.fromarray(grid).resize((grid.shape[1] * scale, grid.shape[0] * scale),
                                       Image.NEAREST)
    atomic_write(path, img.save)


def train_vae(cfg: VAETrainConfig, dataset: str | Path, out: str | Path, progress: bool = True,
              stop_at: int | None = None) -> Path:
    """Train (or resume) the VAE run ``out`` on the frame set ``dataset``. ``stop_at``: stop
    as a signal would after that step (checkpoint, KeyboardInterrupt); for tests."""
    # Lazy open, no hashing (a paper-scale set would be read in full on every start): checksums
    # are checked at generation and by ``l2world verify``.
    ds = ShardedDataset(Path(dataset), verify=False)
    src = FrameSource(ds, cfg.holdout_frac, cfg.eval_frames, cfg.seed)
    if src.resolution != cfg.resolution:
        raise VAERunError(f"resolution={cfg.resolution} but {ds.root} holds "
                          f"{src.resolution}x{src.resolution} frames; pick the matching preset "
                          "or --set resolution=...")
    out = Path(out)
    prepare_run(out, cfg, ds)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    vae = VAE(cfg.model_config()).to(device)
    if cfg.channels_last:
        vae = vae.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(vae.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    rng = np.random.default_rng([cfg.seed, 13])
    total = total_steps(cfg, len(src.train) * src.traj_len)
    ckpt_path, mpath = out / "ckpt.pt", out / "metrics.jsonl"
    step = 0
    if ckpt_path.exists():
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        vae.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        rng.bit_generator.state = ckpt["rng"]
        restore_rng(ckpt, device)
        step = ckpt["step"]

    def save(path: Path):
        save_atomic({"model": vae.state_dict(), "optimizer": opt.state_dict(), "step": step,
                     "total_steps": total, "rng": rng.bit_generator.state,
                     **rng_states(device),
                     "vae_config": cfg.model_config().to_dict(), "train_config": to_dict(cfg)},
                    path)

    def evaluate(row: dict) -> dict:
        score, recons = evaluate_recon(vae, src.eval_frames, cfg, device)
        row["eval_psnr"] = round(score, 4)
        k = cfg.grid_frames
        save_grid(out / "recon.png", src.eval_frames[:k], recons[:k])
        return row

    t_start, data_s, step_s = time.perf_counter(), 0.0, 0.0

    def step_fn(i: int) -> dict:
        nonlocal step, data_s, step_s
        t0 = time.perf_counter()
        x = _to_input(src.sample(rng, cfg.batch_size), device, cfg.channels_last)
        t1 = time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, i, total)
        with torch.autocast(device.type, torch.bfloat16, enabled=cfg.bf16):
            loss, parts = vae_loss(vae, x, kl_weight_at(cfg, i))
        check_finite(out, i, float(loss.detach()), error=VAERunError,
                     hint="; lower lr or check the data")
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(vae.parameters(), cfg.grad_clip)
        opt.step()
        opt.zero_grad(set_to_none=True)
        step = i + 1
        data_s, step_s = data_s + t1 - t0, step_s + time.perf_counter() - t1
        row = {}
        if step % cfg.log_every == 0 or step == total:
            row.update(loss=float(loss.detach()), mse=parts["mse"], kl=parts["kl"],
                       kl_weight=kl_weight_at(cfg, i), lr=opt.param_groups[0]["lr"],
                       grad_norm=float(grad_norm), data_s=round(data_s, 4),
                       step_s=round(step_s, 4),
                       frames_per_s=round(cfg.batch_size * cfg.log_every /
                                          max(data_s + step_s, 1e-9), 1))
            data_s = step_s = 0.0
        if step % cfg.eval_every == 0 or step == total:
            evaluate(row)
        return row

    step = run_loop(step_fn, save, out, step, total, resumed=ckpt_path.exists(),
                    ckpt_every=cfg.ckpt_every, progress=progress,
                    desc=f"train-vae {out.name}", postfix="mse",
                    on_step=None if stop_at is None else lambda s: s >= stop_at,
                    start_row=None if step else evaluate({"step": 0}))
    last = [json.loads(l) for l in mpath.read_text().splitlines() if l.strip()][-1]
    write_json_atomic(out / "summary.json", {
        "step": step, "total_steps": total, "eval_psnr": last.get("eval_psnr"),
        "n_params": n_params(vae), "train_frames": int(len(src.train) * src.traj_len),
        "holdout_trajectories": src.holdout.tolist(), "seconds_this_session":
            round(time.perf_counter() - t_start, 2)})
    return out


def train_vae_from_args(a) -> Path:
    from l2world.config import build
    from l2world.train.vae_config import PRESETS
    presets = [p for item in a.preset for p in item.split(",") if p]
    overrides = list(a.set) + ([f"max_steps={a.max_steps}"] if a.max_steps is not None else [])
    cfg = build(VAETrainConfig, PRESETS, presets, overrides)
    return train_vae(cfg, a.dataset, a.out, progress=not a.no_progress)
