"""``l2world diagnose predictive-coding`` (paper appendix C, "Investigating EL from
perspectives of predictive coding"): at position T, the observation o_T is replaced by the
model's own prediction o_hat_T (from o_1..o_{T-1}), which takes away the correction that the
true frame would bring; the true observations are fed again from o_{T+1} on. The loss of the
one-step prediction of o_{T+k} against the intact run (delta = intact - replaced PSNR;
replaced - intact for MSE; positive = worse) at k = 1 .. k_max, and its correlation over
sequences with the error of the replaced frame (its MSE: pixel MSE for images, the normalised
MSE for raw states, latent MSE without frames).

paper: "compared the accuracy loss in subsequent frames (including k=1 and k=8)"; here: k is
the offset of the one-step prediction after the replaced frame, with the true frames fed back
from T + 1 on (not a k-step rollout), because the question is how long the missing correction
stays in the memory.

Cost: the intact stream once plus k_max steps per T (the replacement forks the stream's state,
``copy_state``); ``naive_replaced`` re-runs every prefix and is the tests' reference.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from scipy import stats

from l2world.eval.diagnose.cli import config_of, shown
from l2world.eval.diagnose.common import (ERROR_METRICS, DiagnoseError, env_summary, header,
                                          loss, open_eval, pick_metric, result_path, tolist,
                                          write_result)
from l2world.eval.diagnose.figures import SPLIT_NAMES, band, cell, label, md_table, panels, save
from l2world.eval.diagnose.registry import Diagnostic, per_dataset, register_diagnostic
from l2world.eval.rollout import at, stream_rollouts
from l2world.models.base import WorldModel, copy_state


@dataclass(frozen=True, kw_only=True)
class PredictiveConfig:
    contexts: tuple[int, ...] = (10, 100, 1000)  # T, the replaced position (those that fit)
    k_max: int = 8  # offsets k = 1 .. k_max after the replaced frame
    sequences: int = 256  # trajectories (the first of the set; all if fewer)
    metric: str | None = None  # None: psnr, else mse, else latent_mse
    batch_size: int = 64
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "contexts", tuple(sorted(set(map(int, self.contexts)))))
        if not self.contexts or self.contexts[0] < 2:
            raise DiagnoseError(f"predictive-coding contexts must be >= 2 (o_T is replaced by "
                                f"the prediction from o_1..o_(T-1)), got {self.contexts}")
        for k in ("k_max", "sequences", "batch_size"):
            if getattr(self, k) < 1:
                raise DiagnoseError(f"predictive-coding {k} must be >= 1, got {getattr(self, k)}")


def _np(errs: dict) -> dict[str, np.ndarray]:
    return {k: v.float().cpu().numpy().astype(np.float64) for k, v in errs.items()}


@torch.no_grad()
def replaced_errors(model: WorldModel, x: dict, contexts, k_max: int
                    ) -> tuple[dict, dict[int, dict]]:
    """(intact stream {metric: [B, L-1]}, {T: {metric: [B, k_max]}}: the one-step errors of
    o_{T+1} .. o_{T+k_max} with o_T replaced by the model's prediction of it)."""
    L = next(iter(x.values())).shape[1]
    want = [T for T in contexts if 2 <= T <= L - k_max]  # o_{T+k_max} in the data
    out, stream, state = {}, {}, None
    for t in range(L - 1):
        pred, state = model.step(at(x, t), state)
        for k, v in model.errors(pred, at(x, t), at(x, t + 1)).items():
            stream.setdefault(k, []).append(v.float().cpu())
        T = t + 2  # pred is o_hat_T, state has seen o_1..o_{T-1}
        if T in want:
            p, s = model.step(model.as_input(pred, at(x, T - 1)), copy_state(state))
            errs = [_np(model.errors(p, at(x, T - 1), at(x, T)))]
            for j in range(2, k_max + 1):
                p, s = model.step(at(x, T + j - 2), s)
                errs.append(_np(model.errors(p, at(x, T + j - 2), at(x, T + j - 1))))
            out[T] = {m: np.stack([e[m] for e in errs], 1) for m in errs[0]}
    return {k: torch.stack(v, 1).numpy().astype(np.float64) for k, v in stream.items()}, out


@torch.no_grad()
def naive_replaced(model: WorldModel, x: dict, T: int, k_max: int) -> dict[str, np.ndarray]:
    """The reference of ``replaced_errors`` at one T: fresh runs over o_1..o_{T-1}, o_hat_T,
    o_{T+1}, ...; {metric: [B, k_max]}."""
    state = None
    for t in range(T - 1):
        pred, state = model.step(at(x, t), state)
    errs = []
    p, state = model.step(model.as_input(pred, at(x, T - 1)), state)
    errs.append(_np(model.errors(p, at(x, T - 1), at(x, T))))
    for j in range(2, k_max + 1):
        p, state = model.step(at(x, T + j - 2), state)
        errs.append(_np(model.errors(p, at(x, T + j - 2), at(x, T + j - 1))))
    return {m: np.stack([e[m] for e in errs], 1) for m in errs[0]}


def correlation(a: np.ndarray, b: np.ndarray) -> dict:
    """Pearson and Spearman correlation of the finite pairs (None where undefined)."""
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
        return {"pearson": None, "spearman": None, "p_pearson": None, "n": int(ok.sum())}
    r, p = stats.pearsonr(a[ok], b[ok])
    return {"pearson": float(r), "spearman": float(stats.spearmanr(a[ok], b[ok])[0]),
            "p_pearson": float(p), "n": int(ok.sum())}


def diagnose_predictive(run, dataset, out, cfg: PredictiveConfig = PredictiveConfig(),
                        checkpoint=None, device: str = "cpu", threads: int = 0,
                        command: str | None = None):
    o = open_eval(run, dataset, checkpoint, device, threads, cfg.seed)
    L = o.length
    contexts = [T for T in cfg.contexts if T + cfg.k_max <= L]
    if not contexts:
        raise DiagnoseError(f"predictive-coding contexts {list(cfg.contexts)} with k_max "
                            f"{cfg.k_max}: none fits {o.dataset}'s trajectories of {L} steps "
                            "(T + k_max <= L)")
    n = min(cfg.sequences, len(o.ds))
    envs = o.env_ids()[:n]
    seen = np.isin(envs, list(o.train_ids))
    delta = {T: [] for T in contexts}
    replaced_err = {T: [] for T in contexts}
    metric = err_metric = None
    for a in range(0, n, cfg.batch_size):
        idx = np.arange(a, min(a + cfg.batch_size, n))
        x = o.batch(idx, contexts[-1] + cfg.k_max)
        stream, repl = replaced_errors(o.model, x, contexts, cfg.k_max)
        metric = pick_metric(stream, cfg.metric)
        err_metric = pick_metric(stream, None, ERROR_METRICS)
        for T in contexts:
            intact = stream[metric][:, T - 1:T - 1 + cfg.k_max]
            delta[T].append(loss(metric, intact, repl[T][metric]))
            replaced_err[T].append(stream[err_metric][:, T - 2])
    rows = []
    for T in contexts:
        d, e = np.concatenate(delta[T]), np.concatenate(replaced_err[T])
        d[~np.isfinite(e)] = np.nan  # no prediction of o_T: the episode ended at T - 1
        rows.append({"T": T, "replaced_error": tolist(e), "delta": [tolist(d[:, j])
                                                                     for j in range(cfg.k_max)],
                     "summary": [env_summary(envs, seen, d[:, j]) for j in range(cfg.k_max)],
                     "correlation": [correlation(e, d[:, j]) for j in range(cfg.k_max)]})
    payload = {**header("predictive-coding", o, cfg.seed, asdict(cfg), command),
               "metric": metric, "error_metric": err_metric, "n_sequences": int(n),
               "env_id": [str(v) for v in envs.tolist()], "seen": seen.tolist(),
               "k": list(range(1, cfg.k_max + 1)), "rows": rows}
    path = result_path(out, "predictive-coding", o.name, payload["dataset"], o.step, cfg.seed)
    return write_result(path, payload)


def _arguments(p) -> None:
    p.add_argument("--contexts", nargs="+", type=int, metavar="T",
                   help=f"replaced positions T (default {shown(PredictiveConfig, 'contexts')})")
    p.add_argument("--k-max", type=int, help="offsets k = 1..K after o_T (default "
                   f"{shown(PredictiveConfig, 'k_max')})")
    p.add_argument("--sequences", type=int,
                   help=f"trajectories (default {shown(PredictiveConfig, 'sequences')})")


def _config(a) -> PredictiveConfig:
    return config_of(PredictiveConfig, a)


def plot_predictive(r: dict, path) -> None:
    fig, (a, b) = panels(2, 5.2, 3.8)
    ks = r["k"]
    for row in r["rows"]:
        for split in SPLIT_NAMES:
            pts = [s.get(split) for s in row["summary"]]
            if all(pts):
                band(a, ks, [p["mean"] for p in pts], [p["ci"] for p in pts],
                     label=f"T={row['T']} {split}")
    a.axhline(0, color="k", lw=0.8)
    a.set(xlabel="k (prediction of o_(T+k))", ylabel=f"delta {r['metric']} (replaced vs intact)",
          title="loss after o_T is replaced")
    a.legend(fontsize=7)
    a.grid(True, alpha=0.3)
    for row in r["rows"]:
        e = np.array(row["replaced_error"], dtype=float)
        for j, marker in ((0, "o"), (len(ks) - 1, "x")):
            d = np.array(row["delta"][j], dtype=float)
            c = row["correlation"][j]["pearson"]
            b.scatter(e, d, s=8, marker=marker, alpha=0.6,
                      label=f"T={row['T']} k={ks[j]} r={c:.2f}" if c is not None else
                      f"T={row['T']} k={ks[j]}")
    b.set(xscale="log", xlabel=f"{r['error_metric']} of the replaced frame",
          ylabel=f"delta {r['metric']}", title="per sequence")
    b.legend(fontsize=7)
    b.grid(True, alpha=0.3)
    fig.suptitle(f"Predictive coding: {label(r)} on {r['dataset']}")
    save(fig, path)


def table_predictive(results) -> list[str]:
    rows = []
    for r in results:
        for x in r["rows"]:
            cells = []
            for j in (0, len(r["k"]) - 1):
                s = x["summary"][j]
                s = s.get("unseen") or s.get("seen")
                c = x["correlation"][j]["pearson"]
                cells += [cell(s["mean"], s["ci"]) if s else "",
                          f"{c:.2f}" if c is not None else ""]
            rows.append([label(r), r["dataset"], x["T"], *cells, x["correlation"][0]["n"]])
    k = results[0]["k"][-1]
    return md_table(["run", "dataset", "T", "delta k=1", "r k=1", f"delta k={k}", f"r k={k}",
                     "sequences"], rows)


register_diagnostic(Diagnostic(
    name="predictive-coding", rank=40, title="predictive coding",
    help="o_T replaced by the model's own prediction: the loss afterwards",
    about="o_T replaced by the model's own prediction of it; the loss of the one-step "
          "prediction of o_(T+k) afterwards (true frames fed from T+1 on) against the intact "
          "run, and its correlation with the error of the replaced frame.",
    add_arguments=_arguments, run=per_dataset(diagnose_predictive, _config),
    plot=plot_predictive, table=table_predictive, combined=False))
