"""Figures and report sections of ``l2world diagnose`` results (``eval.diagnose``), from the
JSON result files alone. ``draw_result`` draws one result's figure beside it (the diagnose
command); ``sections`` finds the results in the report's results directories (and one level
below) and gives one Markdown section per diagnostic, with its figures, table and commands.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker as mticker  # noqa: E402
import numpy as np  # noqa: E402

from l2world.data.format import read_json  # noqa: E402
from l2world.eval.findings import read_roles  # noqa: E402
from l2world.report.labels import labels_of, wrap_title  # noqa: E402

KINDS = ("shuffle", "horizon", "checkpoints", "predictive-coding", "memory-map", "bme")
TITLES = {"shuffle": "context shuffling", "horizon": "how far back the model reads",
          "checkpoints": "checkpoints of one run (transiency)",
          "predictive-coding": "predictive coding", "memory-map": "memory map",
          "bme": "best-matching error (cart-pole)"}
ABOUT = {
    "shuffle": "A fraction f of the first T-1 observations of a T-step context rotated "
               "among themselves, actions in place; the loss of the one-step prediction that "
               "follows against the intact context (positive = worse), at several windows per "
               "trajectory (the first one the prefix o_1..o_T). Paper: the EL model loses more "
               "than the ER model.",
    "horizon": "The model restarted w steps before each scored position t (context "
               "o_(t-w+1..t) only) against the full context o_1..o_t, at the same positions: "
               "the metric lost (positive = worse). A model that learns in context loses more "
               "as w shrinks; one that reads only its last frames loses nothing once w covers "
               "them.",
    "checkpoints": "Several saved checkpoints (runtime.keep_every snapshots and the final one) "
                   "of one run on seen and unseen environments. Paper: the early checkpoint of "
                   "the 4-envs run generalises better to unseen envs than the over-trained one.",
    "predictive-coding": "o_T replaced by the model's own prediction of it; the loss of the "
                         "one-step prediction of o_(T+k) afterwards (true frames fed from "
                         "T+1 on) against the intact run, and its correlation with the error "
                         "of the replaced frame.",
    "memory-map": "The recurrent memory of chosen layers along trajectories of a few envs, "
                  "t-SNE per layer coloured by env; silhouette on the memory's PCA features "
                  "(higher: envs better separated).",
    "bme": "Per environment the best-matching error (the best training env's true simulator "
           "on its trajectories) against the model's one-step error late in the context; below "
           "the diagonal the model beats every training environment (EL).",
}


def find_results(results) -> list[Path]:
    """The ``diagnose-*__*.json`` in the results directories (or beside the results files)
    and one level below."""
    dirs = dict.fromkeys((p if p.is_dir() else p.parent).resolve() for p in map(Path, results))
    return list(dict.fromkeys(f for d in dirs for pat in ("diagnose-*__*.json",
                                                          "*/diagnose-*__*.json")
                              for f in sorted(d.glob(pat))))


def _label(r: dict) -> str:
    return f"{r['run']}@{r['step']}" if r["diagnostic"] != "checkpoints" else r["run"]


def _save(fig, path: Path) -> None:
    for ax in fig.axes:  # T and w ticks as 1, 10, 100 (not 10^0, ...)
        if ax.get_xscale() == "log":
            ax.xaxis.set_major_formatter(mticker.FuncFormatter(lambda v, _: f"{v:g}"))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _band(ax, x, mean, ci, **kw):
    x, mean, ci = (np.asarray(v, dtype=float) for v in (x, mean, ci))
    line, = ax.plot(x, mean, marker="o", ms=3, **kw)
    ax.fill_between(x, mean - ci, mean + ci, color=line.get_color(), alpha=0.2)


def _log_limits(ax, means) -> None:
    """y limits of a log axis from the curves' means (with few envs the CI band reaches
    below zero and would squash the curves)."""
    m = np.asarray([v for v in means if v is not None and v > 0], dtype=float)
    if len(m):
        ax.set_ylim(m.min() / 1.5, m.max() * 1.5)


def _panels(n: int, w: float = 4.6, h: float = 3.6):
    fig, axes = plt.subplots(1, n, figsize=(max(w * n, 6.5), h), squeeze=False)
    return fig, axes[0]


def _by_dataset(results):
    out: dict[str, list] = {}
    for r in results:
        out.setdefault(r["dataset"], []).append(r)
    return out


def _loss_panels(results, path: Path, curves, xlabel: str, ylabel: str, title: str) -> None:
    """One panel per dataset, a band per (label, x, mean, ci) of ``curves(result)``."""
    groups = _by_dataset(results)
    fig, axes = _panels(len(groups))
    for ax, (ds, rs) in zip(axes, groups.items()):
        for r in rs:
            for label, x, mean, ci in curves(r):
                _band(ax, x, mean, ci, label=f"{_label(r)} {label}")
        ax.axhline(0, color="k", lw=0.8)
        ax.set(xscale="log", xlabel=xlabel, title=wrap_title(ds),
               ylabel=f"{rs[0]['metric']} {ylabel}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{title} (mean, 95% CI over envs)")
    _save(fig, path)


def _shuffle_curves(r):
    for split in ("seen", "unseen"):
        for f in sorted({row["fraction"] for row in r["rows"]}):
            pts = [row for row in r["rows"] if row["fraction"] == f and split in row["loss"]]
            if pts:
                yield (f"{split} f={f:g}", [p["T"] for p in pts],
                       [p["loss"][split]["mean"] for p in pts],
                       [p["loss"][split]["ci"] for p in pts])


def _horizon_curves(r):
    for split in ("seen", "unseen"):
        pts = [row for row in r["rows"] if row["split"] == split]
        if pts:
            yield (split, [p["w"] for p in pts], [p["loss"] for p in pts],
                   [p["ci"] for p in pts])


def plot_shuffle(results, path: Path) -> None:
    _loss_panels(results, path, _shuffle_curves, "context length T", "lost to shuffling",
                 "Context shuffling")


def plot_horizon(results, path: Path) -> None:
    _loss_panels(results, path, _horizon_curves, "restart window w (steps of context kept)",
                 "lost against full context", "Horizon control")


def plot_checkpoints(results, path: Path) -> None:
    panels = [(r, split) for r in results for split in ("seen", "unseen")
              if any(row["split"] == split for row in r["rows"])]
    fig, axes = _panels(len(panels))
    for ax, (r, split) in zip(axes, panels):
        for row in (row for row in r["rows"] if row["split"] == split):
            _band(ax, row["T"], row["mean"], row["ci"], label=f"step {row['step']}")
        log_y = r["metric"] not in ("psnr", "ssim")
        ax.set(xscale="log", xlabel="context length T", ylabel=r["metric"],
               yscale="log" if log_y else "linear",
               title=f"{r['run']} on {r['dataset']} ({split})")
        if log_y:
            _log_limits(ax, [m for row in r["rows"] if row["split"] == split
                             for m in row["mean"]])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, title="checkpoint")
    fig.suptitle("Checkpoints side by side (mean, 95% CI over envs)")
    _save(fig, path)


def plot_predictive(r: dict, path: Path) -> None:
    fig, (a, b) = _panels(2, 5.2, 3.8)
    ks = r["k"]
    for row in r["rows"]:
        for split in ("seen", "unseen"):
            pts = [s.get(split) for s in row["summary"]]
            if all(pts):
                _band(a, ks, [p["mean"] for p in pts], [p["ci"] for p in pts],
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
    fig.suptitle(f"Predictive coding: {_label(r)} on {r['dataset']}")
    _save(fig, path)


def plot_memory(r: dict, path: Path) -> None:
    layers = r["results"]
    fig, axes = _panels(len(layers), 3.4, 3.5)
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
    fig.suptitle(f"Memory map: {_label(r)} on {r['dataset']} (t-SNE, coloured by env)")
    _save(fig, path)


def plot_bme_results(results, path: Path) -> None:
    from l2world.report.report import plot_bme  # here: report.report imports this module
    plot_bme([{"dataset": r["dataset"], "train_set": _label(r), "bme": np.array(r["bme"]),
               "error": np.array(r["error"]), "seen": np.array(r["seen"], bool)}
              for r in results], path)


COMBINED = {"shuffle": plot_shuffle, "horizon": plot_horizon, "checkpoints": plot_checkpoints,
            "bme": plot_bme_results}
SINGLE = {"predictive-coding": plot_predictive, "memory-map": plot_memory}


def figures(kind: str, results, out: Path, stem: str) -> list[str]:
    """Draw the figures of results of one kind into out; their file names."""
    if kind in COMBINED:
        COMBINED[kind](results, out / f"{stem}.png")
        return [f"{stem}.png"]
    names = [f"{stem}.png" if len(results) == 1 else f"{stem}_{i}.png"
             for i in range(len(results))]
    for r, name in zip(results, names):
        SINGLE[kind](r, out / name)
    return names


def draw_result(path: Path) -> list[Path]:
    """The figure(s) of one diagnose result, beside it (``<result stem>.png``)."""
    path = Path(path)
    r = read_json(path)
    return [path.parent / n for n in figures(r["diagnostic"], [r], path.parent, path.stem)]


def _cell(mean, ci) -> str:
    return f"{mean:.3g} ± {ci:.2g}"


def _table(head, rows) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(map(str, r)) + " |" for r in rows)]


def table(kind: str, results) -> list[str]:
    rows = []
    if kind == "shuffle":
        contexts = sorted({row["T"] for r in results for row in r["rows"]})
        for r in results:
            for split in ("seen", "unseen"):
                for f in sorted({row["fraction"] for row in r["rows"]}):
                    cells = {row["T"]: row["loss"][split] for row in r["rows"]
                             if row["fraction"] == f and split in row["loss"]}
                    if cells:
                        rows.append([_label(r), r["dataset"], split, f"{f:g}"] + [
                            _cell(cells[T]["mean"], cells[T]["ci"]) if T in cells else ""
                            for T in contexts])
        return _table(["run", "dataset", "split", "f"] + [f"T={T}" for T in contexts], rows)
    if kind == "horizon":
        for r in results:
            rows += [[_label(r), r["dataset"], x["split"], x["w"], _cell(x["loss"], x["ci"]),
                      f"{x['full']:.4g}", f"{x['restarted']:.4g}", x["n_envs"]] for x in r["rows"]]
        return _table(["run", "dataset", "split", "w", f"{results[0]['metric']} lost",
                       "full context", "restarted", "envs"], rows)
    if kind == "checkpoints":
        names = list(results[0]["rows"][0]["ranges"]) if results[0]["rows"] else []
        late = names[-1] if names else ""
        for r in results:
            rows += [[r["run"], r["dataset"], x["split"], x["step"]] + [
                _cell(*x["ranges"][n][:2]) if x["ranges"][n] else "" for n in names] + [
                _cell(*x["vs_last"][late][:2]) if x.get("vs_last", {}).get(late) else ""]
                for x in r["rows"]]
        heads = [f"T{'' if n[0] == '>' else '='}{n}" for n in names]
        return _table(["run", "dataset", "split", "step", *heads,
                       f"{heads[-1] if heads else ''} minus last step (paired per env)"], rows)
    if kind == "predictive-coding":
        for r in results:
            for x in r["rows"]:
                cells = []
                for j in (0, len(r["k"]) - 1):
                    s = x["summary"][j]
                    s = s.get("unseen") or s.get("seen")
                    c = x["correlation"][j]["pearson"]
                    cells += [_cell(s["mean"], s["ci"]) if s else "",
                              f"{c:.2f}" if c is not None else ""]
                rows.append([_label(r), r["dataset"], x["T"], *cells,
                             x["correlation"][0]["n"]])
        k = results[0]["k"][-1]
        return _table(["run", "dataset", "T", "delta k=1", "r k=1", f"delta k={k}",
                       f"r k={k}", "sequences"], rows)
    if kind == "memory-map":
        for r in results:
            rows += [[_label(r), r["dataset"], x["layer"], f"{x['silhouette']:.3f}",
                      f"{x['silhouette_2d']:.3f}"] for x in r["results"]]
        return _table(["run", "dataset", "layer", "silhouette", "silhouette (2-D)"], rows)
    for r in results:
        for split in ("seen", "unseen"):
            if split in r["bme_summary"]:
                b, e = r["bme_summary"][split], r["error_summary"][split]
                rows.append([_label(r), r["dataset"], split, b["n_envs"],
                             _cell(b["mean"], b["ci"]), _cell(e["mean"], e["ci"]),
                             f"{r['fraction_below'][split]:.2f}"])
    return _table(["run", "dataset", "split", "envs", "BME", "model error", "envs below BME"],
                  rows)


def sections(results, out: Path) -> list[str]:
    """Markdown: one section per diagnostic kind found in the results directories (figures
    drawn into out); [] when there are none."""
    found: dict[str, list] = {}
    labels = labels_of(read_roles(results))  # the maze demo's sets by role
    for f in find_results(results):
        r = read_json(f)
        if "dataset" in r:
            r["dataset"] = labels.set(r["dataset"])
        if r.get("diagnostic") in KINDS:
            found.setdefault(r["diagnostic"], []).append(r)
    if not found:
        return []
    md = ["## Diagnostics", "",
          "From `l2world diagnose WHAT` result files (docs/diagnostics.md); every interval is "
          "a 95% t-interval over environments of each environment's mean.", ""]
    for kind in (k for k in KINDS if k in found):
        rs = found[kind]
        names = figures(kind, rs, out, f"diagnose_{kind}")
        md += [f"## Diagnostic: {kind}", "", f"**{TITLES[kind]}.** {ABOUT[kind]}", "",
               " ".join(f"![{kind}]({n})" for n in names), "", *table(kind, rs), "",
               "Commands:", "", "```", *dict.fromkeys(r["command"] or "(Python API: " +
                                                        json.dumps(r["config"]) + ")"
                                                        for r in rs), "```", ""]
    return md
