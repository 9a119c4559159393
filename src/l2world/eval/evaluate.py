"""``l2world evaluate``: any registered world model on an evaluation set whose spec fits it.

One recurrent pass per trajectory (constant memory, batched over trajectories) gives the
one-step prediction metrics of o_{t+1} at every position t (the model's ``errors``: normalised
MSE for raw states; PSNR, SSIM, pixel and latent MSE for images), rows with k = 1; at each
context length T of ``contexts`` the state is forked and rolled out k steps (``eval.rollout``),
rows with k in ``horizons`` (k > 1) at t = T. ``restarts=(w, ...)`` adds the
horizon control: the same prediction with the state restarted w steps before t (context
o_{t-w+1..t} only), written as metric ``<metric>@w<w>``; w = 1 is the model at T = 1. A model
that learns in context loses more the smaller w is; one that only uses the last frames does
not. Cart-pole sets also get the best-matching error of every environment.

Memory is bounded: trajectories are streamed in time chunks with the state carried, and the
batch, the chunk, the frames per ``prepare_inputs`` call and the result rows buffered are fitted
to a byte budget (``max_bytes``, default half the available RAM; ``eval.memory``), so a set of
10K-step frame trajectories never has to be in memory whole.

Results go to ``OUT/<run>__<dataset>__step<NNNNNNN>__seed<S>.parquet`` (one file per run,
checkpoint step, dataset and eval seed, so an early and the final checkpoint never overwrite
each other), written to a temporary name and renamed when complete, with the evaluation config
and counts in the ``.json`` beside it (docs/metrics.md).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from l2world.data.format import ShardedDataset, read_json, write_json_atomic
from l2world.data.spec import env_table_of, spec_of
from l2world.errors import L2WorldError
from l2world.eval import memory
from l2world.eval.results import ResultsWriter, check_run_name
from l2world.eval.rollout import Stream, at, stream_rollouts
from l2world.models.base import WorldModel
from l2world.data.batches import gather, to_tensors
from l2world.runs import load_run


class EvalError(L2WorldError, ValueError):
    """An evaluation setting out of range."""


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    contexts: tuple[int, ...] = (1, 10, 100, 1000, 10000)  # T of the forked rollouts (those < L)
    horizons: tuple[int, ...] = (1, 2, 4, 8)  # k of the forked rollouts (those with T + k <= L)
    restarts: tuple[int, ...] = ()  # w of the horizon control (metric <m>@w<w>)
    restart_t_min: int = 101  # restarted predictions at positions t >= this ...
    restart_stride: int = 10  # ... every this many steps
    batch_size: int = 512  # trajectories per batch (at most: max_bytes may ask for fewer)
    max_bytes: int = 0  # budget of the batch's buffers (0: half the available RAM; eval.memory)
    seed: int = 0  # eval seed: part of the results key; seeds torch and numpy
    bme_transitions: int = 256  # cart-pole: transitions per env of the best-matching error

    def __post_init__(self):
        for key in ("contexts", "horizons", "restarts"):
            v = tuple(sorted(set(int(i) for i in getattr(self, key))))
            if v and v[0] < 1:
                raise EvalError(f"evaluate {key}: values must be >= 1, got {v[0]}")
            object.__setattr__(self, key, v)
        if not self.horizons:
            raise EvalError("evaluate horizons: at least one k (1 = one-step only)")
        for key in ("restart_t_min", "restart_stride", "batch_size", "bme_transitions"):
            if getattr(self, key) < 1:
                raise EvalError(f"evaluate {key} must be >= 1, got {getattr(self, key)}")
        if self.max_bytes < 0:
            raise EvalError(f"evaluate max_bytes must be >= 0 (0: automatic), got "
                            f"{self.max_bytes}")


@torch.no_grad()
def stream_errors(model: WorldModel, x: dict) -> dict[str, np.ndarray]:
    """{metric: [N, T-1]} of the recurrent one-step prediction of o_{t+1} from the whole
    context o_1..o_t (NaN where the model has no valid target)."""
    return stream_rollouts(model, x)[0]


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


def results_path(out: Path, run: str, dataset: str, step: int, seed: int) -> Path:
    """The results file of one (run, dataset, checkpoint step, eval seed)."""
    return Path(out) / f"{run}__{dataset}__step{step:07d}__seed{seed}.parquet"


_C = EvalConfig  # the settings' defaults are the dataclass's


def evaluate(run: str | Path, dataset: str | Path, out: str | Path,
             batch_size: int = _C.batch_size, checkpoint: str | Path | None = None,
             bme_transitions: int = _C.bme_transitions, device: str = "cpu",
             progress: bool = True, restarts=_C.restarts, restart_t_min: int = _C.restart_t_min,
             restart_stride: int = _C.restart_stride, threads: int = 0, contexts=_C.contexts,
             horizons=_C.horizons, seed: int = _C.seed, max_bytes: int = _C.max_bytes) -> Path:
    cfg = EvalConfig(contexts=contexts, horizons=horizons, restarts=restarts,
                     restart_t_min=restart_t_min, restart_stride=restart_stride,
                     batch_size=batch_size, max_bytes=max_bytes, seed=seed,
                     bme_transitions=bme_transitions)
    run, out = Path(run), Path(out)
    if threads > 0:
        torch.set_num_threads(threads)
    torch.manual_seed(cfg.seed)
    model, meta = load_run(run, checkpoint, device)
    ds = ShardedDataset(dataset)
    spec = spec_of(ds.manifest, f"{dataset}/manifest.json")
    keys = list(model.eval_keys(spec))
    env_key = env_table_of(ds.manifest, ds.root).key  # None: each trajectory its own env
    if ds.manifest.get("split") != "eval":
        print(f"note: {dataset} is a training set ({ds.manifest['name']}), evaluating anyway")
    name, train_set, ds_name = run.name, meta["dataset"]["name"], ds.manifest["name"]
    step = meta["checkpoint"]["step"]
    train_ids = set(read_json(run / "train_envs.json")["ids"])
    check_run_name(out, name, run)  # results are keyed by the run's name
    path = results_path(out, name, ds_name, step, cfg.seed)
    t0 = time.perf_counter()
    dev = next(model.parameters()).device
    plan = _plan(model, ds, keys, cfg, dev)
    writer = ResultsWriter(path, name, train_set, ds_name, step, cfg.seed, plan.flush_rows)
    try:
        for a in tqdm(range(0, len(ds), plan.batch_size), desc=f"evaluate {name} on {ds_name}",
                      disable=not progress, dynamic_ncols=True):
            idx = np.arange(a, min(a + plan.batch_size, len(ds)))
            env = gather(ds, idx, None, 0, [env_key])[env_key] if env_key else idx
            _write_batch(writer, model, ds, keys, idx, cfg, plan, env,
                         np.isin(env, list(train_ids)))
        info = {"model": name, "run_dir": str(run.resolve()), "model_name": model.name,
                "train_set": train_set,
                "dataset": ds_name, "dataset_path": str(Path(dataset).resolve()),
                "checkpoint": meta["checkpoint"], "n_trajectories": len(ds),
                "config": asdict(cfg), "memory": asdict(plan), "seconds": None}
        if ds.manifest.get("kind") == "cartpole":
            info.update(_cartpole_bme(ds, writer, run, cfg.bme_transitions))
        if ds.manifest.get("config", {}).get("view") in ("topdown-raw", "topdown"):
            info.update(_maze_references(ds, writer, spec, train_ids, plan.batch_size))
        writer.commit()
    except BaseException:
        writer.abort()
        raise
    info["seconds"] = round(time.perf_counter() - t0, 2)
    write_json_atomic(path.with_suffix(".json"), info)
    return path


def _trajectory_length(ds: ShardedDataset, keys) -> int:
    shapes = [ds.manifest["shards"][0]["files"][k]["shape"] for k in keys]
    return int(next(shape[1] for shape in shapes if len(shape) >= 2))


def _plan(model: WorldModel, ds: ShardedDataset, keys, cfg: EvalConfig, dev) -> memory.Plan:
    """Batch, chunk, encoder batch and results buffer under cfg.max_bytes, from the manifest
    and a probe of the model on three steps of one trajectory (``memory.TensorPeak``; its RNG
    draws undone, so results do not change)."""
    L = _trajectory_length(ds, keys)
    fp = dict(L=L, step_bytes=memory.step_bytes(ds.manifest, keys), state_bytes=0)
    if L >= 3:
        with torch.random.fork_rng(devices=[dev] if dev.type == "cuda" else []):
            fp.update(_probe(model, to_tensors(gather(ds, np.zeros(1, np.int64),
                                                      np.zeros(1, np.int64), 3, keys), dev)))
    fp = memory.Footprint(**fp, lookback=max(cfg.restarts, default=1),
                          lookahead=max(cfg.horizons), restart_stride=cfg.restart_stride,
                          restarts=len(cfg.restarts))
    return memory.plan(fp, len(ds), cfg.batch_size, cfg.max_bytes or memory.default_max_bytes())


@torch.no_grad()
def _probe(model: WorldModel, raw: dict) -> dict:
    """Footprint fields measured on one trajectory of 3 steps: what ``prepare_inputs`` adds
    per step and its peak per frame, and the state, its growth and the peak of a step with its
    errors (``memory.TensorPeak``: tensors made by torch ops)."""
    with memory.TensorPeak() as enc:
        x = model.prepare_inputs(raw)
    derived = sum(_nbytes(v) for k, v in x.items() if v is not raw.get(k)) // 3
    state, sizes, work, n_metrics = None, [0, 0], 0, 0
    for t in range(2):
        with memory.TensorPeak() as m:
            pred, state = model.step(at(x, t), state)
            n_metrics = len(model.errors(pred, at(x, t), at(x, t + 1)))
        sizes[t], work = _nbytes(state), max(work, m.peak)
    return dict(derived_bytes=derived, encode_bytes=-(-enc.peak // 3), work_bytes=work,
                state_bytes=sizes[0], state_growth=max(0, sizes[1] - sizes[0]),
                n_metrics=n_metrics)


def _nbytes(state) -> int:
    if isinstance(state, torch.Tensor):
        return state.numel() * state.element_size()
    if isinstance(state, dict):
        state = list(state.values())
    return sum(_nbytes(s) for s in state) if isinstance(state, (list, tuple)) else 0


def _prepare(model: WorldModel, x: dict, frames: int) -> dict:
    """``model.prepare_inputs`` on pieces of x of at most ``frames`` trajectory steps (0: all
    at once), put back together: what it precomputes per step does not depend on the other
    steps (the protocol), and its working memory is then the plan's encoder term."""
    n = len(next(iter(x.values())))
    S = max((v.shape[1] for v in x.values() if v.ndim >= 2), default=1)
    if not frames or n * S <= frames:
        return model.prepare_inputs(x)
    rows, steps = (frames // S, S) if frames >= S else (1, frames)
    out, made = dict(x), set()
    for b0 in range(0, n, rows):
        for t0 in range(0, S, steps):
            def cut(v):
                return v[b0:b0 + rows, t0:t0 + steps] if v.ndim >= 2 else v[b0:b0 + rows]
            part = {k: cut(v) for k, v in x.items()}
            for k, v in model.prepare_inputs(part).items():
                if v is part.get(k):
                    continue
                if k not in made:  # the whole [n, S, ...] (or [n, ...]) output, filled piecewise
                    made.add(k)
                    out[k] = v.new_empty((n, S, *v.shape[2:]) if v.ndim >= 2 else (n, *v.shape[1:]))
                cut(out[k])[...] = v
    return out


def _write_batch(writer: ResultsWriter, model: WorldModel, ds: ShardedDataset, keys,
                 idx: np.ndarray, cfg: EvalConfig, plan: memory.Plan, env: np.ndarray,
                 seen: np.ndarray) -> None:
    """The rows of one batch of trajectories, streamed ``plan.chunk`` steps at a time: one-step
    (k = 1) at every t, restarted one-step (metric <m>@w<w>) where asked, and once the stream
    is through, forked k > 1 at t = T in cfg.contexts."""
    L = _trajectory_length(ds, keys)
    stream = Stream(model, len(idx), L, cfg.contexts, cfg.horizons)
    lookback = max(cfg.restarts, default=1) - 1
    dev = next(model.parameters()).device
    for a in range(0, L - 1, plan.chunk):
        e = min(a + plan.chunk, L - 1)
        lo, hi = max(0, a - lookback), min(L, e + stream.lookahead)
        b = gather(ds, idx, np.full(len(idx), lo), hi - lo, keys)
        x = _prepare(model, to_tensors(b, dev), plan.encode_batch)
        results = [(m, v, np.arange(a, e) + 1, 1) for m, v in stream.feed(x, lo, a, e).items()]
        if e == L - 1:
            ctx, forked = np.array(cfg.contexts), stream.forked(masked=True)
            for i, k in enumerate(cfg.horizons):
                if k > 1:
                    results += [(m, g[:, :, i], ctx, k) for m, g in forked.items()]
        for w in cfg.restarts:
            pos = restart_positions(L, w, cfg.restart_t_min, cfg.restart_stride)
            pos = pos[(pos >= a) & (pos < e)]
            if len(pos):
                results += [(f"{m}@w{w}", v, pos + 1, 1)
                            for m, v in restart_errors(model, x, w, pos - lo).items()]
        del x, b
        _add_rows(writer, results, env, seen, idx)


def _add_rows(writer: ResultsWriter, results, env, seen, idx) -> None:
    """results [(metric, err [N, P], t [P], k)] -> rows where err is not NaN."""
    for metric, err, t, k in results:
        ok = ~np.isnan(err)
        grid = lambda v: np.broadcast_to(v, err.shape)[ok]  # noqa: E731
        writer.add(grid(env[:, None]), grid(seen[:, None]), grid(idx[:, None]),
                   grid(t[None, :]), k, metric, err[ok])


def _maze_references(ds, writer: ResultsWriter, spec, train_ids: set, batch_size: int) -> dict:
    """The top-down rung's reference learners and recall lag at every target, as k = 1 rows
    beside the model's (``eval.references``: from the data alone, the same for every model):
    in mse on raw sets, in pixel_mse and psnr on frame sets."""
    from l2world.eval.references import frame_references, reference_errors
    window = int(ds.manifest["config"]["window"])
    raw = ds.manifest["config"]["view"] == "topdown-raw"
    for a in range(0, len(ds), batch_size):
        idx = np.arange(a, min(a + batch_size, len(ds)))
        b = gather(ds, idx, None, 0, ["obs" if raw else "frames", "action", "pose", "task_id"])
        try:
            ref = (reference_errors(b["obs"], b["action"], b["pose"], window, spec.obs_scale)
                   if raw else frame_references(b["frames"], b["action"], b["pose"], window))
        except ValueError as e:
            raise EvalError(f"evaluate {ds.root}: {e}") from e
        t = np.arange(b["action"].shape[1] - 1) + 1
        grid = lambda v, shape: np.broadcast_to(v, shape).ravel()  # noqa: E731
        seen = np.isin(b["task_id"], list(train_ids))
        for metric, v in ref.items():
            writer.add(grid(b["task_id"][:, None], v.shape), grid(seen[:, None], v.shape),
                       grid(idx[:, None], v.shape), grid(t[None, :], v.shape), 1, metric,
                       v.ravel())
    return {"references": sorted(ref)}


def _cartpole_bme(ds, writer: ResultsWriter, run: Path, n_transitions: int) -> dict:
    """Best-matching error rows of every env (a cart-pole plug-in: it needs the simulator)."""
    from l2world.data.generate import load_env_table
    from l2world.eval.bme import best_matching_error
    train_ids, train_params = load_env_table(run / "train_envs.json")
    cat = gather(ds, np.arange(len(ds)), None, 0, ["obs", "action", "terminated", "env_id"])
    envs, bme, best = best_matching_error(cat["obs"], cat["action"], cat["terminated"],
                                          cat["env_id"], train_params, n_transitions)
    seen_ids = set(train_ids.tolist())
    seen = np.array([e in seen_ids for e in envs.tolist()])
    writer.add(envs, seen, -1, -1, -1, "bme", bme)
    return {"n_envs": int(len(envs)), "n_seen_envs": int(seen.sum()),
            "best_matching_train_env_id": dict(zip(map(str, envs.tolist()),
                                                   train_ids[best].tolist()))}
