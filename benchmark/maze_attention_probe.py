"""Is an attention layer looking things up? For a run with exact attention (``mixers`` with an
``a``, or ``--model transformer``) on a top-down raw set: per head, the attention mass that the
query at step t puts on the keys j whose previous step matches it, (o_{j-1}, a_{j-1}) ==
(o_t, a_t) — the keys an induction-style lookup reads (value o_j = the successor of the
earlier visit) — against the share of such keys among the t visible ones (what uniform
attention would give). Split by the target's recall tag (recent: latest match within 100
steps; old: further back). A lookup shows as mass >> share, long before the error drops.

    python benchmark/maze_attention_probe.py RUN DATASET [--checkpoint CKPT] [--n 4]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from l2world.data.format import ShardedDataset
from l2world.data.revisits import OLD_LAG, recall_lag
from l2world.models.attention import CausalSelfAttention
from l2world.data.batches import gather, to_tensors
from l2world.runs import load_run


def match_matrix(obs: np.ndarray, action: np.ndarray) -> np.ndarray:
    """bool [T, T]: m[t, j] = j >= 1, j <= t and (o_{j-1}, a_{j-1}) == (o_t, a_t)."""
    rows = np.ascontiguousarray(obs.reshape(len(obs), -1))
    keys = [r.tobytes() + bytes([int(a)]) for r, a in zip(rows, action)]
    ids = np.unique(np.array(keys, dtype=object), return_inverse=True)[1]
    m = ids[:, None] == np.concatenate([[-1], ids[:-1]])[None, :]
    return np.tril(m)


@torch.no_grad()
def probe(run: str, dataset: str, checkpoint: str | None = None, n: int = 4) -> dict:
    model, meta = load_run(run, checkpoint)
    ds = ShardedDataset(dataset)
    spec = model.spec
    b = gather(ds, np.arange(min(n, len(ds))), None, 0, list(spec.step_keys))
    x = to_tensors(b, "cpu")
    inputs = {}
    layers = [(i, blk) for i, blk in enumerate(model.seq.blocks)
              if isinstance(blk.mixer, CausalSelfAttention)]

    def keep(i):
        def hook(module, args, output):
            inputs[i] = args[0]  # returns None: the output stays as it is
        return hook

    hooks = [blk.mixer.register_forward_hook(keep(i)) for i, blk in layers]
    out = {"run": str(run), "step": meta["checkpoint"]["step"], "layers": {}}
    stats = {}
    for traj in range(x[spec.obs_key].shape[0]):
        inputs.clear()
        one = {k: v[traj:traj + 1] for k, v in x.items()}
        obs, action, reset = model._inputs(one)
        model(obs, action, reset)
        o, a = b[spec.obs_key][traj], b[spec.action_key][traj]
        m = torch.from_numpy(match_matrix(o, a))
        lag = recall_lag(o, a)
        tags = {"recent": (lag > 0) & (lag <= OLD_LAG), "old": lag > OLD_LAG}
        share = m.sum(1) / torch.arange(1, len(o) + 1)
        for i, blk in layers:
            p = blk.mixer.attention_probs(inputs[i])[0]  # [H, T, T]
            mass = (p * m).sum(-1)  # [H, T]
            for tag, sel in tags.items():
                sel = torch.from_numpy(sel)
                s = stats.setdefault((i, tag), {"mass": [], "share": []})
                s["mass"].append(mass[:, sel])
                s["share"].append(share[sel])
    for (i, tag), s in stats.items():
        mass, share = torch.cat(s["mass"], 1), torch.cat(s["share"])
        out["layers"].setdefault(str(i + 1), {})[tag] = {
            "mass_per_head": mass.mean(1).tolist(), "share": float(share.mean()),
            "best_head_mass": float(mass.mean(1).max()), "n_targets": int(share.numel())}
    for h in hooks:
        h.remove()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run")
    p.add_argument("dataset")
    p.add_argument("--checkpoint")
    p.add_argument("--n", type=int, default=4, help="trajectories")
    a = p.parse_args()
    print(json.dumps(probe(a.run, a.dataset, a.checkpoint, a.n), indent=1))


if __name__ == "__main__":
    main()
