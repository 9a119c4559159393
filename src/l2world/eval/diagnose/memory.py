"""``l2world diagnose memory-map`` (paper appendix C, "EL and ER in navigation world models
implicitly perform global mapping"): the recurrent memory phi_t of chosen layers along 12
trajectories of 4 unseen environments (3 each), embedded with t-SNE per layer and coloured by
environment; the silhouette score per layer says how well the memory separates the envs
(higher: better; 0: no separation).

The memory comes from the model's optional ``memory_features(state)`` ({layer: [B, F]}, the GSA
state hk, hv flattened for the L2World models). Layers default to 1, L/3, 2L/3, L (the paper's
1, 6, 12, 18 of 18). Points: the memory after every ``stride``-th step (default: at most
``max_points`` per trajectory), reduced by PCA to ``pca_dim`` dimensions (t-SNE's usual first
step; the features have H M (K + V) dimensions), then t-SNE to 2. The silhouette score is
computed on the PCA features (``silhouette``) and on the 2-D embedding the figure shows
(``silhouette_2d``). paper: the score of "trajectories from each environment as individual
classes", on an unstated space; here: both.

For the paper's figure the 4 environments differ only in topology (homogeneous mazes); that is
a property of the evaluation set given (``--dataset``), not of this diagnostic.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from l2world.eval.diagnose.cli import config_of, shown
from l2world.eval.diagnose.common import (DiagnoseError, header, open_eval, result_path,
                                          write_result)
from l2world.eval.diagnose.figures import label, md_table, panels, plt, save
from l2world.eval.diagnose.registry import Diagnostic, per_dataset, register_diagnostic
from l2world.eval.rollout import at
from l2world.models.base import WorldModel


@dataclass(frozen=True, kw_only=True)
class MemoryConfig:
    layers: tuple[int, ...] = ()  # 1-based layers; () = 1, L/3, 2L/3, L
    n_envs: int = 4  # environments
    per_env: int = 3  # trajectories per environment
    include_seen: bool = False  # also pick environments of the training set
    max_points: int = 200  # memory states per trajectory (every stride-th step)
    pca_dim: int = 50
    perplexity: float = 30.0  # t-SNE (lowered where there are few points)
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "layers", tuple(sorted(set(map(int, self.layers)))))
        for k in ("n_envs", "per_env", "max_points", "pca_dim"):
            if getattr(self, k) < 1:
                raise DiagnoseError(f"memory-map {k} must be >= 1, got {getattr(self, k)}")
        if self.n_envs < 2:
            raise DiagnoseError("memory-map n_envs must be >= 2 (a silhouette needs 2 classes)")


def default_layers(n_layers: int) -> list[int]:
    """1, L/3, 2L/3, L (rounded, unique): 1, 6, 12, 18 for L = 18."""
    return sorted({1, max(1, round(n_layers / 3)), max(1, round(2 * n_layers / 3)), n_layers})


def pick_trajectories(envs: np.ndarray, train_ids: set, n_envs: int, per_env: int,
                      include_seen: bool) -> np.ndarray:
    """Indices [n_envs * per_env]: the first ``per_env`` trajectories of the first ``n_envs``
    envs (in order of appearance) that have that many (and are unseen unless include_seen)."""
    order = list(dict.fromkeys(envs.tolist()))
    chosen = []
    for e in order:
        if not include_seen and e in train_ids:
            continue
        rows = np.nonzero(envs == e)[0]
        if len(rows) >= per_env:
            chosen.append(rows[:per_env])
        if len(chosen) == n_envs:
            return np.concatenate(chosen)
    raise DiagnoseError(f"memory-map needs {n_envs} {'' if include_seen else 'unseen '}envs "
                        f"with >= {per_env} trajectories each; the set has {len(chosen)} "
                        "(generate a larger evaluation set, or pass --include-seen)")


@torch.no_grad()
def memory_trace(model: WorldModel, x: dict, layers, stride: int
                 ) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """({layer: [B, P, F]} memory after steps t = stride, 2 stride, ... (1-based), t [P])."""
    L = next(iter(x.values())).shape[1]
    state, keep, ts = None, {layer: [] for layer in layers}, []
    for t in range(L):
        _, state = model.step(at(x, t), state)
        if (t + 1) % stride == 0:
            feats = model.memory_features(state)
            missing = [layer for layer in layers if layer not in feats]
            if missing:
                raise DiagnoseError(f"model {model.name!r} has no memory layer {missing[0]} "
                                    f"(layers 1..{max(feats)})")
            for layer in layers:
                keep[layer].append(feats[layer].float().cpu().numpy())
            ts.append(t + 1)
    return {layer: np.stack(v, 1) for layer, v in keep.items()}, np.array(ts)


def embed(features: np.ndarray, labels: np.ndarray, cfg: MemoryConfig) -> dict:
    """features [n, F], labels [n] -> {"xy": [n, 2] t-SNE, "silhouette", "silhouette_2d"}."""
    from sklearn.decomposition import PCA
    from sklearn.manifold import TSNE
    from sklearn.metrics import silhouette_score
    n = len(features)
    f = features - features.mean(0)
    dim = min(cfg.pca_dim, n - 1, f.shape[1])
    z = PCA(dim, random_state=cfg.seed).fit_transform(f) if dim < f.shape[1] else f
    perplexity = min(cfg.perplexity, max(2.0, (n - 1) / 3))
    xy = TSNE(2, perplexity=perplexity, init="pca", random_state=cfg.seed).fit_transform(z)
    constant = np.allclose(z, z[0])
    return {"xy": xy, "silhouette": float(silhouette_score(z, labels)) if not constant else 0.0,
            "silhouette_2d": float(silhouette_score(xy, labels)), "perplexity": perplexity}


def diagnose_memory(run, dataset, out, cfg: MemoryConfig = MemoryConfig(), checkpoint=None,
                    device: str = "cpu", threads: int = 0, command: str | None = None):
    o = open_eval(run, dataset, checkpoint, device, threads, cfg.seed)
    if type(o.model).memory_features is WorldModel.memory_features:
        o.model.memory_features(None)  # the protocol's ModelError: "exposes no memory"
    n_layers = o.model.cfg.n_layers if hasattr(o.model.cfg, "n_layers") else None
    layers = list(cfg.layers) or (default_layers(n_layers) if n_layers else [])
    if not layers:
        raise DiagnoseError(f"model {o.model.name!r} has no n_layers: pass --layers")
    envs = o.env_ids()
    try:
        idx = pick_trajectories(envs, o.train_ids, cfg.n_envs, cfg.per_env, cfg.include_seen)
    except DiagnoseError as e:
        raise DiagnoseError(f"{o.dataset}: {e}") from None
    stride = max(1, -(-o.length // cfg.max_points))
    feats, ts = memory_trace(o.model, o.batch(idx), layers, stride)
    labels = np.repeat(envs[idx], len(ts))  # [B * P], trajectory-major
    traj = np.repeat(idx, len(ts))
    out_layers = []
    for layer in layers:
        f = feats[layer].reshape(-1, feats[layer].shape[-1])
        e = embed(f, np.array([str(v) for v in labels]), cfg)
        out_layers.append({"layer": layer, "silhouette": e["silhouette"],
                           "silhouette_2d": e["silhouette_2d"], "perplexity": e["perplexity"],
                           "features": int(f.shape[1]),
                           "xy": np.round(e["xy"], 3).tolist()})
    payload = {**header("memory-map", o, cfg.seed, asdict(cfg), command),
               "n_layers": n_layers, "layers": layers, "stride": stride,
               "t": np.tile(ts, len(idx)).tolist(), "env_id": [str(v) for v in labels.tolist()],
               "trajectory": traj.tolist(),
               "seen": [bool(v in o.train_ids) for v in envs[idx].tolist()],
               "results": out_layers}
    path = result_path(out, "memory-map", o.name, payload["dataset"], o.step, cfg.seed)
    return write_result(path, payload)


def _arguments(p) -> None:
    p.add_argument("--layers", nargs="+", type=int, metavar="L",
                   help="1-based layers (default 1, L/3, 2L/3, L)")
    p.add_argument("--envs", type=int,
                   help=f"environments (default {shown(MemoryConfig, 'n_envs')})")
    p.add_argument("--per-env", type=int,
                   help=f"trajectories per env (default {shown(MemoryConfig, 'per_env')})")
    p.add_argument("--include-seen", action="store_true", help="also training-set envs")
    p.add_argument("--max-points", type=int, help="memory states per trajectory (default "
                   f"{shown(MemoryConfig, 'max_points')})")


def _config(a) -> MemoryConfig:
    return config_of(MemoryConfig, a, {"n_envs": "envs"})


def plot_memory(r: dict, path) -> None:
    layers = r["results"]
    fig, axes = panels(len(layers), 3.4, 3.5)
    env = np.array(r["env_id"])
    envs = list(dict.fromkeys(env.tolist()))
    cmap = plt.get_cmap("tab10")
    for ax, lay in zip(axes, layers):
        xy = np.array(lay["xy"])
        for i, e in enumerate(envs):
            ax.scatter(*xy[env == e].T, s=4, color=cmap(i % 10), label=f"env {e}")
        ax.set(title=f"layer {lay['layer']}: silhouette {lay['silhouette']:.2f}",
               xticks=[], yticks=[])
    axes[-1].legend(fontsize=7, markerscale=3)
    fig.suptitle(f"Memory map: {label(r)} on {r['dataset']} (t-SNE, coloured by env)")
    save(fig, path)


def table_memory(results) -> list[str]:
    rows = [[label(r), r["dataset"], x["layer"], f"{x['silhouette']:.3f}",
             f"{x['silhouette_2d']:.3f}"] for r in results for x in r["results"]]
    return md_table(["run", "dataset", "layer", "silhouette", "silhouette (2-D)"], rows)


register_diagnostic(Diagnostic(
    name="memory-map", rank=50, title="memory map",
    help="t-SNE and silhouette of the recurrent memory per layer",
    about="The recurrent memory of chosen layers along trajectories of a few envs, t-SNE per "
          "layer coloured by env; silhouette on the memory's PCA features (higher: envs "
          "better separated).",
    add_arguments=_arguments, run=per_dataset(diagnose_memory, _config), plot=plot_memory,
    table=table_memory, combined=False))
