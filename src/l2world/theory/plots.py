"""Figures, table and report of ``l2world theory bounds``, built from OUT/results/*.csv.gz
(the aggregate files, not ``__repeats``) and OUT/summary.json alone."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from l2world.eval.results import read_results  # noqa: E402
from l2world.theory.sweeps import file_stem  # noqa: E402

COLORS = {"ER-argmax": "C0", "ER-bayes": "C1", "EL-counts": "C2"}
SWEEP_AXIS = {"envs": "|E|", "complexity": "|S||A|", "diversity": "diversity w",
              "iwl": "in-weights error eps of p_hat_e"}
Y_FLOOR = 1e-4                         # log axes: ER's error on seen envs reaches exactly 0


def load(out: Path) -> tuple[dict, dict]:
    out = Path(out)
    files = sorted(p for p in (out / "results").glob("*.csv.gz") if "__" not in p.name)
    if not files:
        raise FileNotFoundError(f"{out / 'results'}: no theory results files")
    return read_results(files), json.loads((out / "summary.json").read_text())


def grid(res: dict, label: str, split: str, model: str, metric: str = "tv"):
    """(T [nT], values [U, nT]) of the aggregate rows of one family, split, model, metric."""
    m = ((res["train_set"] == label) & (res["dataset"] == split) & (res["model"] == model)
         & (res["metric"] == metric) & (res["t"] >= 1))
    t, ti = np.unique(res["t"][m], return_inverse=True)
    envs, ei = np.unique(res["env_id"][m], return_inverse=True)
    out = np.full((len(envs), len(t)), np.nan)
    out[ei, ti] = res["value"][m]
    return t, out


def curve(res: dict, label: str, split: str, model: str, metric: str = "tv"):
    """(T, mean over e0, Monte-Carlo 95 % half-width of that mean) [nT] each; the half-width
    combines the per-e0 ``tv_ci95`` rows (0 for metrics without them)."""
    t, v = grid(res, label, split, model, metric)
    if not len(v):                          # a split without e0 (n_unseen = 0)
        return t, np.empty(0), np.empty(0)
    _, ci = grid(res, label, split, model, "tv_ci95") if metric == "tv" else (t, 0 * v)
    return t, v.mean(0), np.sqrt((ci ** 2).sum(0)) / len(v)


def _panel(ax, res, fam, split, q_metric):
    label, t_min = fam["label"], fam["constants"]["el_t_min"]
    for model, color in COLORS.items():
        t, mu, ci = curve(res, label, split, model)
        ax.plot(t, np.maximum(mu, Y_FLOOR), color=color, label=model)
        ax.fill_between(t, np.maximum(mu - ci, Y_FLOOR), np.maximum(mu + ci, Y_FLOOR),
                        color=color, alpha=0.2, lw=0)
    t, q, _ = curve(res, label, split, "EL-counts", q_metric)
    ax.plot(t, np.maximum(q, Y_FLOOR), color="C2", lw=0.8, ls=":", label=f"EL {q_metric}")
    t, b, _ = curve(res, label, split, "bound-ER", "bound")
    ax.plot(t, np.maximum(b, Y_FLOOR), color="C0", ls="--", label="bound-ER")
    t, b, _ = curve(res, label, split, "bound-EL", "bound")
    ok = t > t_min
    ax.plot(t[~ok], b[~ok], color="C2", ls=(0, (1, 3)), lw=1)
    ax.plot(t[ok], b[ok], color="C2", ls="--", label="bound-EL (T > T_min)")
    ax.set(xscale="log", yscale="log", ylim=(Y_FLOOR, 2), xlabel="context length T",
           title=f"{split} e0 (n = {len(fam['splits'][split]['envs'])})")
    ax.grid(alpha=0.3, which="both", lw=0.3)


def plot_family(res: dict, summary: dict, label: str, path: Path) -> Path:
    """TV vs T, log-log: the three learners (mean over e0, band: Monte-Carlo 95 % CI of that
    mean), EL's (1 - delta) quantile and both bounds (EL's dotted where T <= T_min)."""
    fam = summary["families"][label]
    q_metric = f"tv_q{round(100 * (1 - summary['config']['delta']))}"
    splits = [s for s in ("seen", "unseen") if s in fam["splits"]]
    fig, axes = plt.subplots(1, len(splits), figsize=(5.2 * len(splits), 4), squeeze=False)
    for ax, split in zip(axes[0], splits):
        _panel(ax, res, fam, split, q_metric)
    axes[0, 0].set_ylabel("TV(p_hat, p_e0), mean over (s, a)")
    axes[0, -1].legend(fontsize=7, loc="lower left")
    fig.suptitle(label, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_sweep(res: dict, summary: dict, sweep: str, path: Path) -> Path:
    """Per sweep: ER-argmax (solid) and EL (dashed) on seen and unseen e0 for each swept
    value, and the crossing T (EL below ER from there on) against the swept value."""
    info = summary["sweeps"][sweep]
    values, labels = info["values"], info["labels"]
    cmap = plt.get_cmap("viridis")
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for k, (v, label) in enumerate(zip(values, labels)):
        color = cmap(k / max(1, len(values) - 1))
        for ax, split in zip(axes[:2], ("seen", "unseen")):
            for model, ls in (("ER-argmax", "-"), ("EL-counts", "--")):
                t, mu, _ = curve(res, label, split, model)
                ax.plot(t, np.maximum(mu, Y_FLOOR), color=color, ls=ls,
                        label=f"{v}" if model == "ER-argmax" else None)
    for ax, split in zip(axes[:2], ("seen", "unseen")):
        ax.set(xscale="log", yscale="log", ylim=(Y_FLOOR, 1), xlabel="T",
               title=f"{split}: ER-argmax (solid), EL-counts (dashed)")
        ax.grid(alpha=0.3, lw=0.3)
    axes[0].set_ylabel("TV")
    axes[1].legend(title=SWEEP_AXIS[sweep], fontsize=7)
    x = np.array(values, dtype=float)
    for split, marker, color in (("seen", "o", "C3"), ("unseen", "s", "C4")):
        for kind, ls in (("measured_argmax", "-"), ("bound", "--")):
            y = [summary["families"][lab]["splits"].get(split, {}).get("crossing", {})
                 .get(kind, {}).get("t") for lab in labels]
            y = np.array([np.nan if v is None else v for v in y], dtype=float)
            axes[2].plot(x, y, marker=marker, ls=ls, color=color,
                         label=f"{split}, {'measured' if kind != 'bound' else 'bounds'}")
    axes[2].set(xscale="symlog" if (x <= 0).any() else "log", yscale="log",
                xlabel=SWEEP_AXIS[sweep], ylabel="crossing T (EL < ER from there on)",
                title="crossings (missing: EL never below ER)")
    axes[2].legend(fontsize=7)
    axes[2].grid(alpha=0.3, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_violations(res: dict, summary: dict, path: Path, max_envs: int = 6) -> Path | None:
    """ER-argmax on each unseen e0 whose bound fails, with the bound, BME and the error of
    the KL-closest env (where argmax recognition converges)."""
    hits = {}
    for label, fam in summary["families"].items():
        for v in fam["checks"].get("ER-argmax mean <= bound-ER", {}).get("violations", []):
            hits.setdefault((label, v["split"], v["env_id"]), v["t"])
    if not hits:
        return None
    keys = list(hits)[:max_envs]
    cols = min(3, len(keys))
    rows = -(-len(keys) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.ravel()[len(keys):]:
        ax.axis("off")
    for ax, (label, split, env) in zip(axes.ravel(), keys):
        sel = ((res["train_set"] == label) & (res["dataset"] == split)
               & (res["env_id"] == env))
        for model, metric, style in (("ER-argmax", "tv", "-"), ("bound-ER", "bound", "--")):
            m = sel & (res["model"] == model) & (res["metric"] == metric) & (res["t"] >= 1)
            ax.plot(res["t"][m], res["value"][m], style, label=model)
        level = {}
        for metric, style in (("bme", ":"), ("tv_kl_env", "-.")):
            level[metric] = res["value"][sel & (res["metric"] == metric)][0]
            ax.axhline(level[metric], ls=style, color="k", lw=0.8, label=metric)
        ax.axvline(hits[(label, split, env)], color="r", lw=0.6, label="first violation")
        # zoomed on the gap between BME and the KL-closest env's error, where it fails
        gap = level["tv_kl_env"] - level["bme"]
        ax.set(xscale="log", xlabel="T", xlim=(1e3, None), title=f"{label}\n{split} {env}",
               ylim=(level["bme"] - 2 * gap, level["tv_kl_env"] + 3 * gap))
        ax.title.set_fontsize(8)
        ax.grid(alpha=0.3, lw=0.3)
    axes[0, 0].set_ylabel("TV")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt_cross(c: dict | None) -> str:
    if not c or c["kind"] == "never":
        return "never"
    return f"{c['t']:.3g}" + (" (from T=1)" if c["kind"] == "always" else "")


def markdown_table(summary: dict) -> str:
    """One row per family: constants, unseen BME, how many unseen e0 have a forward-KL-
    closest (e*) or reverse-KL-closest (the paper's e0_hat) env that is not the TV-closest,
    crossings and bound violations."""
    head = ("| family | alpha | D | T_min (EL) | BME unseen | unseen e0: e* / e0_hat not "
            "TV-closest | crossing seen: measured / bounds"
            " | crossing unseen: measured / bounds | ER violations | EL violations |")
    lines = [head, "|---" * 10 + "|"]
    for label, f in summary["families"].items():
        c, s = f["constants"], f["splits"]
        cross = [f"{_fmt_cross(s[k]['crossing']['measured_argmax'])} / "
                 f"{_fmt_cross(s[k]['crossing']['bound'])}" if k in s else "-"
                 for k in ("seen", "unseen")]
        n_er = len(f["checks"]["ER-argmax mean <= bound-ER"]["violations"])
        n_el = sum(len(v["violations"]) for k, v in f["checks"].items()
                   if k.startswith("EL") and "outside" not in k)
        bme = f"{s['unseen']['mean_bme']:.3f}" if "unseen" in s else "-"
        d = s.get("unseen", {}).get("closest_differ")
        differ = f"{d['forward_kl_vs_tv']} / {d['reverse_kl_vs_tv']} of {d['n']}" if d else "-"
        lines.append(f"| {label} | {c['alpha']:.2f} | {c['max_tv']:.3f} | {c['el_t_min']:.0f} "
                     f"| {bme} | {differ} | {cross[0]} | {cross[1]} | {n_er} | {n_el} |")
    return "\n".join(lines) + "\n"


def _violation_lines(summary: dict, limit: int = 30) -> list[str]:
    lines = []
    for label, f in summary["families"].items():
        for check, v in f["checks"].items():
            for x in v["violations"]:
                lines.append(f"- {label}, {check}, {x['split']} {x['env_id']}, T={x['t']:.0f}: "
                             f"measured {x['measured']:.4g} > bound {x['bound']:.4g} "
                             f"(+{x['excess']:.3g}, x{x['ratio']:.3f}"
                             f"{', significant' if x['significant'] else ''})")
    more = len(lines) - limit
    return lines[:limit] + ([f"- ... and {more} more (summary.json)"] if more > 0 else [])


def render(out: Path) -> Path:
    """Write OUT/fig_*.png, OUT/table.md and OUT/report.md; return the report's path."""
    out = Path(out)
    res, summary = load(out)
    figs = [plot_family(res, summary, label, out / f"fig_family_{file_stem(label)}.png")
            for label in summary["families"]]
    sweep_figs = [plot_sweep(res, summary, s, out / f"fig_sweep_{s}.png")
                  for s in summary["sweeps"]]
    vfig = plot_violations(res, summary, out / "fig_violations.png")
    table = markdown_table(summary)
    (out / "table.md").write_text(table)
    checks = [f"- {k}: {n} violating points" for k, n in summary["violations"].items()]
    differ = [f["splits"]["unseen"]["closest_differ"] for f in summary["families"].values()
              if "unseen" in f["splits"]]
    n = sum(d["n"] for d in differ)
    if n:
        checks.append(f"- unseen e0 whose forward-KL-closest env e* is not the TV-closest: "
                      f"{sum(d['forward_kl_vs_tv'] for d in differ)} of {n}; whose paper's "
                      f"e0_hat (reverse KL) is not: {sum(d['reverse_kl_vs_tv'] for d in differ)}"
                      f" of {n}")
    text = ["# Theorem 1 with ideal learners", "",
            f"Config: `config.json`; {len(summary['families'])} families in "
            f"{summary['seconds']:.1f} s. Definitions: docs/theory.md.", "", table,
            "## Bound checks", "", *checks, "", *_violation_lines(summary), "",
            "## Figures", "", *[f"![{p.stem}]({p.name})" for p in sweep_figs],
            *([f"![violations]({vfig.name})"] if vfig else []),
            *[f"![{p.stem}]({p.name})" for p in figs], ""]
    path = out / "report.md"
    path.write_text("\n".join(text))
    return path
