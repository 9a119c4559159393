"""``l2world evaluate``: one recurrent pass per trajectory (constant memory, batched over
trajectories); the one-step prediction error at every position t, plus the best-matching error
of every evaluation environment, written as long-form results."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from l2world.data.format import ShardedDataset, read_json
from l2world.data.generate import load_env_table
from l2world.eval.bme import best_matching_error
from l2world.eval.results import write_rows
from l2world.models.world_model import RawWorldModel, WorldModelConfig
from l2world.train.data import gather
from l2world.train.trainer import RunError, load_checkpoint, resolve_device


def load_run(run: str | Path, checkpoint: str | Path | None = None, device: str = "cpu"):
    """(model in eval mode, run meta) of a run directory."""
    run = Path(run)
    cpath = run / "config.json"
    if not cpath.exists():
        raise RunError(f"{run}: not an l2world run (no config.json)")
    meta = read_json(cpath)
    ckpt = Path(checkpoint) if checkpoint else run / "ckpt.pt"
    if not ckpt.exists():
        raise RunError(f"{ckpt}: no checkpoint (has the run trained yet?)")
    model = RawWorldModel(WorldModelConfig(**meta["model"]))
    load_checkpoint(ckpt, model)
    return model.to(resolve_device(device)).eval(), meta


@torch.no_grad()
def one_step_errors(model: RawWorldModel, obs, action, reset, terminated) -> np.ndarray:
    """Normalised MSE [N, T-1] of the recurrent one-step prediction of o_{t+1}; NaN where the
    step ended an episode (no successor in the data)."""
    dev = next(model.parameters()).device
    obs_t, act_t, reset_t = (torch.from_numpy(x).to(dev) for x in (obs, action, reset))
    target = model.normalise(obs_t[:, 1:])
    err = torch.empty(obs.shape[0], obs.shape[1] - 1, device=dev)
    state = None
    for t in range(obs.shape[1] - 1):
        pred, state = model.step(obs_t[:, t], act_t[:, t], reset_t[:, t], state)
        err[:, t] = ((pred - target[:, t]) ** 2).mean(-1)
    err = err.cpu().numpy().astype(np.float64)
    err[terminated[:, :-1]] = np.nan
    return err


def evaluate(run: str | Path, dataset: str | Path, out: str | Path, batch_size: int = 512,
             checkpoint: str | Path | None = None, bme_transitions: int = 256,
             device: str = "cpu", progress: bool = True) -> Path:
    run, out = Path(run), Path(out)
    model, meta = load_run(run, checkpoint, device)
    ds = ShardedDataset(dataset, kind="cartpole")
    if ds.manifest["split"] != "eval":
        print(f"note: {dataset} is a training set ({ds.manifest['name']}), evaluating anyway")
    name, train_set, ds_name = run.name, meta["dataset"]["name"], ds.manifest["name"]
    train_ids, train_params = load_env_table(run / "train_envs.json")
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}__{ds_name}.csv.gz"
    t0 = time.perf_counter()
    kept = []
    seen_ids = set(train_ids.tolist())
    mode = "wt"
    keys = ["obs", "action", "reset", "terminated", "env_id"]
    for a in tqdm(range(0, len(ds), batch_size), desc=f"evaluate {name} on {ds_name}",
                  disable=not progress, dynamic_ncols=True):
        idx = np.arange(a, min(a + batch_size, len(ds)))
        b = gather(ds, idx, None, 0, keys=keys)
        err = one_step_errors(model, b["obs"], b["action"], b["reset"], b["terminated"])
        n, T1 = err.shape
        rows = ~np.isnan(err)
        traj = np.broadcast_to(idx[:, None], (n, T1))[rows]
        env = np.broadcast_to(b["env_id"][:, None], (n, T1))[rows]
        seen = np.isin(env, train_ids)
        context = np.broadcast_to(np.arange(1, T1 + 1), (n, T1))[rows]
        write_rows(path, name, train_set, ds_name, env, seen, traj, context, "mse", err[rows], mode)
        mode = "at"
        kept.append({k: b[k] for k in ("obs", "action", "terminated", "env_id")})
    cat = {k: np.concatenate([b[k] for b in kept]) for k in kept[0]}
    envs, bme, best = best_matching_error(cat["obs"], cat["action"], cat["terminated"],
                                          cat["env_id"], train_params, bme_transitions)
    seen = np.array([e in seen_ids for e in envs.tolist()])
    minus = -np.ones(len(envs), dtype=np.int64)
    write_rows(path, name, train_set, ds_name, envs, seen, minus, minus, "bme", bme, "at")
    info = {"model": name, "train_set": train_set, "dataset": ds_name,
            "dataset_path": str(Path(dataset).resolve()), "n_trajectories": len(ds),
            "n_envs": int(len(envs)), "n_seen_envs": int(seen.sum()),
            "best_matching_train_env_id": dict(zip(map(str, envs.tolist()),
                                                   train_ids[best].tolist())),
            "seconds": round(time.perf_counter() - t0, 2)}
    with open(out / f"{name}__{ds_name}.json", "w") as f:
        json.dump(info, f, indent=1)
    return path
