"""``l2world evaluate``: any registered world model on an evaluation set whose spec fits it.

One recurrent pass per trajectory (constant memory, batched over trajectories) gives the
one-step prediction metrics of o_{t+1} at every position t (the model's ``errors``: normalised
MSE for raw states; PSNR, pixel and latent MSE for images). ``restarts=(w, ...)`` adds the
horizon control: the same prediction with the state restarted w steps before t (context
o_{t-w+1..t} only), written as metric ``<metric>@w<w>``; w = 1 is the model at T = 1. A model
that learns in context loses more the smaller w is; one that only uses the last frames does
not. Cart-pole sets also get the best-matching error of every environment. Results are written
to a temporary name and renamed when complete, so a killed evaluation leaves no results file.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from l2world.data.format import ShardedDataset, read_json, write_json_atomic
from l2world.data.spec import spec_of
from l2world.eval.results import write_rows
from l2world.models.base import WorldModel
from l2world.train.data import gather, to_tensors
from l2world.train.run import load_run

ENV_KEYS = ("env_id", "task_id")  # per-trajectory env identifier, cart-pole then maze


def _at(x: dict, t) -> dict:
    return {k: v[:, t] for k, v in x.items()}


@torch.no_grad()
def stream_errors(model: WorldModel, x: dict) -> dict[str, np.ndarray]:
    """{metric: [N, T-1]} of the recurrent one-step prediction of o_{t+1} from the whole
    context o_1..o_t (NaN where the model has no valid target)."""
    T = next(iter(x.values())).shape[1]
    out: dict[str, list] = {}
    state = None
    for t in range(T - 1):
        pred, state = model.step(_at(x, t), state)
        for k, v in model.errors(pred, _at(x, t), _at(x, t + 1)).items():
            out.setdefault(k, []).append(v.float().cpu())
    return {k: torch.stack(v, 1).numpy().astype(np.float64) for k, v in out.items()}


@torch.no_grad()
def restart_errors(model: WorldModel, x: dict, w: int, positions: np.ndarray
                   ) -> dict[str, np.ndarray]:
    """{metric: [N, P]}: prediction of o_{p+1} from a fresh state fed o_{p-w+1..p} only
    (positions p are 0-based step indices with p >= w - 1)."""
    n = next(iter(x.values())).shape[0]
    idx = positions[None, :] - w + 1 + np.arange(w)[:, None]  # [w, P] steps fed
    flat = lambda v, t: v[:, t].reshape(n * len(positions), *v.shape[2:])  # noqa: E731
    state = None
    for j in range(w):
        pred, state = model.step({k: flat(v, idx[j]) for k, v in x.items()}, state)
    cur = {k: flat(v, positions) for k, v in x.items()}
    nxt = {k: flat(v, positions + 1) for k, v in x.items()}
    return {k: v.float().cpu().numpy().astype(np.float64).reshape(n, len(positions))
            for k, v in model.errors(pred, cur, nxt).items()}


def restart_positions(T: int, w: int, t_min: int, stride: int) -> np.ndarray:
    """0-based positions p >= max(w - 1, t_min - 1) with a successor, every ``stride``-th."""
    return np.arange(max(w - 1, t_min - 1), T - 1, stride)


def evaluate(run: str | Path, dataset: str | Path, out: str | Path, batch_size: int = 512,
             checkpoint: str | Path | None = None, bme_transitions: int = 256,
             device: str = "cpu", progress: bool = True, restarts=(), restart_t_min: int = 101,
             restart_stride: int = 10, threads: int = 0) -> Path:
    run, out = Path(run), Path(out)
    if threads > 0:
        torch.set_num_threads(threads)
    model, meta = load_run(run, checkpoint, device)
    ds = ShardedDataset(dataset)
    spec = spec_of(ds.manifest, f"{dataset}/manifest.json")
    keys = list(model.eval_keys(spec))
    env_key = next((k for k in ENV_KEYS if k in ds.keys), None)
    if ds.manifest.get("split") != "eval":
        print(f"note: {dataset} is a training set ({ds.manifest['name']}), evaluating anyway")
    name, train_set, ds_name = run.name, meta["dataset"]["name"], ds.manifest["name"]
    train_ids = set(read_json(run / "train_envs.json")["ids"])
    path = out / f"{name}__{ds_name}.csv.gz"
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    t0 = time.perf_counter()
    dev = next(model.parameters()).device
    mode = "wt"
    for a in tqdm(range(0, len(ds), batch_size), desc=f"evaluate {name} on {ds_name}",
                  disable=not progress, dynamic_ncols=True):
        idx = np.arange(a, min(a + batch_size, len(ds)))
        b = gather(ds, idx, None, 0, keys + ([env_key] if env_key else []))
        env = b.pop(env_key) if env_key else idx
        x = model.prepare_inputs(to_tensors(b, dev))
        T = next(iter(x.values())).shape[1]
        seen = np.isin(env, list(train_ids))
        results = [(m, v, np.arange(T - 1)) for m, v in stream_errors(model, x).items()]
        for w in restarts:
            pos = restart_positions(T, w, restart_t_min, restart_stride)
            if len(pos):
                results += [(f"{m}@w{w}", v, pos)
                            for m, v in restart_errors(model, x, w, pos).items()]
        out.mkdir(parents=True, exist_ok=True)  # after the first read: a bad set makes no dir
        for metric, err, pos in results:
            ok = ~np.isnan(err)
            grid = lambda v: np.broadcast_to(v, err.shape)[ok]  # noqa: E731
            write_rows(tmp, name, train_set, ds_name, grid(env[:, None]), grid(seen[:, None]),
                       grid(idx[:, None]), grid(pos[None, :] + 1), metric, err[ok], mode)
            mode = "at"
    info = {"model": name, "model_name": model.name, "train_set": train_set,
            "dataset": ds_name, "dataset_path": str(Path(dataset).resolve()),
            "checkpoint": meta["checkpoint"], "n_trajectories": len(ds), "restarts": list(restarts),
            "seconds": None}
    if ds.manifest.get("kind") == "cartpole":
        info.update(_cartpole_bme(ds, tmp, name, train_set, ds_name, run, bme_transitions))
    os.replace(tmp, path)
    info["seconds"] = round(time.perf_counter() - t0, 2)
    write_json_atomic(out / f"{name}__{ds_name}.json", info)
    return path


def _cartpole_bme(ds, tmp: Path, name, train_set, ds_name, run: Path, n_transitions: int) -> dict:
    """Best-matching error rows of every env (a cart-pole plug-in: it needs the simulator)."""
    from l2world.data.generate import load_env_table
    from l2world.eval.bme import best_matching_error
    train_ids, train_params = load_env_table(run / "train_envs.json")
    cat = gather(ds, np.arange(len(ds)), None, 0, ["obs", "action", "terminated", "env_id"])
    envs, bme, best = best_matching_error(cat["obs"], cat["action"], cat["terminated"],
                                          cat["env_id"], train_params, n_transitions)
    seen_ids = set(train_ids.tolist())
    seen = np.array([e in seen_ids for e in envs.tolist()])
    minus = -np.ones(len(envs), dtype=np.int64)
    write_rows(tmp, name, train_set, ds_name, envs, seen, minus, minus, "bme", bme, "at")
    return {"n_envs": int(len(envs)), "n_seen_envs": int(seen.sum()),
            "best_matching_train_env_id": dict(zip(map(str, envs.tolist()),
                                                   train_ids[best].tolist()))}
