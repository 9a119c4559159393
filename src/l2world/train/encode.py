"""``l2world encode``: a frame set through a trained VAE's encoder into a latent store, so that
stage 2 never runs the encoder (docs/vae.md has the schema).

The store is an l2world dataset (docs/datasets.md): ``dataset.json`` first, one atomic shard
per source shard (``latent_mean`` / ``latent_std`` float32 [N, T, Z], ``action`` and the
source's other non-frame keys copied), ``tasks.json`` copied, ``manifest.json`` last with kind
``latent`` and a spec naming the VAE (path, checkpoint sha256, config) and the source set.
Re-running resumes at the first unwritten shard; a dir holding something else is refused.
"""

from __future__ import annotations

import hashlib
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from l2world.data.format import (FORMAT, DatasetError, ShardedDataset, check_request,
                                 finished_shard, write_shard)
from l2world.data.spec import DataSpec, env_table_of, spec_of
from l2world.data.verify import verify_dataset
from l2world.data.writer import DatasetWriter
from l2world.models.vae import VAE, VAEError, frames_to_input, load_vae, read_checkpoint
from l2world.runs import resolve_device

COPIED_FILES = ("tasks.json", "envs.json")  # whichever the source has


def latent_spec(src: DataSpec, vae_info: dict, source: dict) -> DataSpec:
    z = int(vae_info["config"]["latent_dim"])
    return DataSpec("latent", "latent_mean", (z,), "float32", src.n_actions,
                    action_key=src.action_key, reset_key=src.reset_key,
                    terminated_key=src.terminated_key,
                    extra={"std_key": "latent_std", "vae": vae_info, "source": source})


@torch.no_grad()
def encode_frames(vae: VAE, frames: np.ndarray, batch_size: int, device: torch.device,
                  bar=None) -> tuple[np.ndarray, np.ndarray]:
    """uint8 frames [N, T, H, W, 3] (a memory map is fine) -> float32 mean, std [N, T, Z],
    encoded ``batch_size`` frames at a time (batches may span trajectories), channels_last
    (docs/vae.md: encode 1.1-1.6x faster on this CPU; same codes within 1e-5)."""
    n, t = frames.shape[:2]
    flat = frames.reshape(n * t, *frames.shape[2:])
    means, stds = [], []
    for a in range(0, n * t, batch_size):
        x = frames_to_input(torch.from_numpy(np.array(flat[a:a + batch_size])).to(device))
        x = x.contiguous(memory_format=torch.channels_last)
        m, s = vae.encode(x)
        means.append(m.float().cpu().numpy())
        stds.append(s.float().cpu().numpy())
        if bar is not None:
            bar.update(len(x))
    z = means[0].shape[-1]
    return (np.concatenate(means).reshape(n, t, z).astype(np.float32),
            np.concatenate(stds).reshape(n, t, z).astype(np.float32))


def _check_finished(vae_path: Path) -> None:
    """A run dir must hold a finished VAE; a checkpoint file given explicitly is taken as is."""
    if vae_path.is_dir():
        _, ckpt, _ = read_checkpoint(vae_path)
        if ckpt.get("step", 0) < ckpt.get("total_steps", 0):
            raise VAEError(f"{vae_path}: train-vae run not finished (step {ckpt['step']} of "
                           f"{ckpt['total_steps']}); finish it, or pass {vae_path}/ckpt.pt")


def encode_dataset(vae_path: str | Path, dataset: str | Path, out: str | Path,
                   batch_size: int = 256, device: str = "cpu", progress: bool = True,
                   threads: int = 0) -> Path:
    """Write the latent store of ``dataset`` under ``out``; returns ``out``. ``threads``:
    torch threads (0: torch's default)."""
    vae_path, src_dir, out = Path(vae_path), Path(dataset), Path(out)
    if batch_size < 1:
        raise DatasetError(f"encode: --batch-size must be >= 1, got {batch_size}")
    _check_finished(vae_path)
    vae, info = load_vae(vae_path)
    src = ShardedDataset(src_dir)  # manifest only; verified below, once, if there is work
    sspec = spec_of(src.manifest, str(src_dir / "manifest.json"))
    res = vae.cfg.resolution
    if sspec.obs_kind != "image" or tuple(sspec.obs_shape) != (res, res, 3):
        raise DatasetError(f"{src_dir}: holds {sspec.obs_kind} observations of shape "
                           f"{tuple(sspec.obs_shape)}; the VAE {vae_path} encodes {res}x{res}x3 "
                           "frames")
    source = {"path": str(src_dir.resolve()), "name": src.manifest.get("name"),
              "manifest_sha256": hashlib.sha256((src_dir / "manifest.json").read_bytes())
              .hexdigest(), "resolution": res}
    request = {"format": FORMAT, "kind": "latent", "name": src.manifest.get("name"),
               "source_manifest_sha256": source["manifest_sha256"], "vae_sha256": info["sha256"]}
    # a complete store returns before the source is hashed (a rerun of the demo would otherwise
    # re-read every frame of the set)
    check_request(out, request)
    if (out / "manifest.json").exists():
        return out
    verify_dataset(src_dir, progress=False)  # checksums verified: the store vouches for them
    w = DatasetWriter(out, request, "latent", src.manifest.get("name"),
                      src.manifest.get("split"), env_table_of(src.manifest, src_dir))
    w.begin()
    for name in COPIED_FILES:
        if (src_dir / name).exists():
            shutil.copyfile(src_dir / name, out / name)
    if threads > 0:
        torch.set_num_threads(threads)
    dev = resolve_device(device)
    vae.to(dev, memory_format=torch.channels_last)
    t0 = time.perf_counter()
    n_frames = sum(int(np.prod(e["files"][sspec.obs_key]["shape"][:2]))
                   for e in src.manifest["shards"])
    bar = tqdm(total=n_frames, desc=f"encode {out.name}", unit="frame", disable=not progress,
               dynamic_ncols=True)
    entries = []
    with bar:
        for i, shard in enumerate(src.shards):
            frames = shard.arrays[sspec.obs_key]
            done = finished_shard(out, i)
            if done is not None and done["n_trajectories"] == shard.n:
                entries.append(done)
                bar.update(shard.n * frames.shape[1])
                continue
            mean, std = encode_frames(vae, frames, batch_size, dev, bar)
            arrays = {"latent_mean": mean, "latent_std": std}
            arrays.update({k: np.asarray(v) for k, v in shard.arrays.items()
                           if k != sspec.obs_key})
            entries.append(write_shard(out, i, arrays))
    cfg = src.manifest.get("config", {})
    spec = latent_spec(sspec, info, source)
    w.shards, w.timing = entries, {"encode_seconds": round(time.perf_counter() - t0, 3)}
    return w.finish(
        {"traj_len": cfg.get("traj_len"), "n_trajectories": len(src), "n_envs": cfg.get("n_envs"),
         "latent_dim": vae.cfg.latent_dim, "resolution": res, "source_config": cfg}, spec,
        {"tasks_file": src.manifest["tasks_file"]} if "tasks_file" in src.manifest else {})


def encode_from_args(a) -> Path:
    """``l2world encode``: the flags given; the others take ``encode_dataset``'s defaults."""
    from l2world.cli_help import given
    return encode_dataset(a.vae, a.dataset, a.out, progress=not a.no_progress,
                          **given(a, {k: k for k in ("batch_size", "device", "threads")}))
