"""``l2world report``: figures (PNG), a Markdown report and the same as one self-contained HTML
page (``report/html.py``), built from results files alone, with a section per diagnostic
whose ``l2world diagnose`` results lie in the results directories (``report/diagnostics.py``)."""

from __future__ import annotations

import html
import json

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker as mticker  # noqa: E402
import numpy as np  # noqa: E402

from l2world.errors import L2WorldError  # noqa: E402
from l2world.eval.aggregate import bme_pairs, error_in_range, error_vs_context  # noqa: E402
from l2world.eval.results import read_results, result_files  # noqa: E402
from l2world.report.tables import paper_tables, recall_tag_section  # noqa: E402
from l2world.report.html import write_html  # noqa: E402
from l2world.data.format import read_json  # noqa: E402
from l2world.eval.findings import findings_section, read_roles  # noqa: E402
from l2world.eval.metrics import is_curve, metric_info, ranked, references  # noqa: E402
from l2world.report.diagnostics import find_results  # noqa: E402
from l2world.report.labels import Labels, labels_of, wrap_title  # noqa: E402
from l2world.report.diagnostics import sections as diagnostic_sections  # noqa: E402

DATASET_ORDER = ["eval-seen-4envs", "eval-scope1", "eval-scope2"]
TITLES = {"eval-seen-4envs": "Seen (4-envs' environments)", "eval-scope1": "Unseen, Scope 1",
          "eval-scope2": "Unseen, Scope 2"}
TRAIN_ORDER = ["1-env", "4-envs", "16-envs", "8k-envs-scope1", "8k-envs-scope12"]
RANGES = [(1, 1), (2, 10), (11, 100), (101, 10**9)]


def pick_metric(res: dict, metric: str | None = None) -> str:
    """The error metric to report: ``metric`` if given (it must be in the results), else the
    best-ranked one present (``eval.metrics``), else the first curve metric present."""
    present = [m for m in dict.fromkeys(res["metric"].tolist()) if is_curve(m)]
    if metric is not None:
        if metric not in present:
            raise L2WorldError(f"metric {metric!r} is not in the results; present: "
                               f"{', '.join(present) or 'none'}")
        return metric
    known = ranked(present)
    if not (known or present):
        raise L2WorldError("the results hold no error metric (only bme rows)")
    return (known or present)[0]


def _ordered(values, order):
    values = list(dict.fromkeys(values))
    return [v for v in order if v in values] + [v for v in values if v not in order]


def _colours(models):
    cmap = plt.get_cmap("tab10")
    return {m: cmap(i % 10) for i, m in enumerate(models)}


LINESTYLES = ["-", "--", ":", "-."]


def _series(curves) -> str:
    """Colour curves by training set, or by model (with a line style per training set) where
    one training set has several models (the theory lab's ideal learners share their trained
    model's set)."""
    per_set = {}
    for c in curves:
        per_set.setdefault(c["train_set"], set()).add(c["model"])
    return "train_set" if all(len(m) == 1 for m in per_set.values()) else "model"


def _panel_title(ds: str, curves, labels: Labels = Labels()) -> str:
    """The dataset's title or role, or its name with whether its envs were seen in training
    (wrapped: long set names would run into the next panel's title)."""
    if ds in TITLES or labels.set_title(ds):
        return TITLES.get(ds) or labels.set_title(ds)
    seen = [c.get("seen_fraction") for c in curves if c["dataset"] == ds]
    seen = [f for f in seen if f is not None]
    if not seen:
        return wrap_title(ds)
    f = float(np.mean(seen))
    return wrap_title(f"{ds} ({'seen' if f == 1 else 'unseen' if f == 0 else f'{f:.0%} seen'})")


def _plain_log_ticks(ax, t) -> None:
    """T tick labels as 1, 10, 100 (not 10^0, ...), and the minor ones where T spans less
    than a decade (else the axis would show one label or 2 x 10^0)."""
    fmt = mticker.FuncFormatter(lambda v, _: f"{v:g}")
    ax.xaxis.set_major_formatter(fmt)
    if len(t) and t.max() < 10 * t.min():
        ax.xaxis.set_minor_formatter(fmt)


def plot_error_vs_context(curves, path: Path, metric: str = "mse", refs=None,
                          title: str | None = None, ylabel: str | None = None,
                          data_refs=None, labels: Labels = Labels()) -> None:
    """Curves of ``metric`` vs T per dataset panel; ``refs`` {label: (curves, line style)} are
    drawn in the colour of their model, thinner, with their own line style; ``data_refs``
    {label: (curves, line style, grey)} once per panel (the first model's curve: they are the
    same for every model). ``labels``: runs and sets by role (the maze demo), the set names
    under the panels."""
    datasets = labels.order(_ordered([c["dataset"] for c in curves], DATASET_ORDER), "sets")
    by = _series(curves)
    models = _ordered([c[by] for c in curves], TRAIN_ORDER)
    if labels.runs:  # the roles' order (many, few, short), whatever the colours follow
        runs = labels.order([c["model"] for c in curves], "runs")
        models.sort(key=lambda m: min(runs.index(c["model"]) for c in curves if c[by] == m))
    col = _colours(models)
    sets = _ordered([c["train_set"] for c in curves], TRAIN_ORDER)
    ls = {t: LINESTYLES[i % len(LINESTYLES)] if by == "model" else "-"
          for i, t in enumerate(sets)}
    # one panel gets room for the suptitle and the axis label
    # constrained: titles, the legend outside and the set names below all get their room
    fig, axes = plt.subplots(1, len(datasets), figsize=(max(4.6 * len(datasets), 7.5), 3.8),
                             sharey=True, squeeze=False, layout="constrained")
    refs = refs or {}
    data_refs = data_refs or {}
    means = np.concatenate([c["mean"] for c in curves]
                           + [c["mean"] for v in data_refs.values() for c in v[0]])
    means = means[np.isfinite(means) & (means > 0)]
    log_y = not metric_info(metric).higher_is_better
    # at most 4 decades below the largest mean: ideal learners can reach ~0 on seen envs
    ylim = (max(means.min() / 3, means.max() * 3e-4), means.max() * 3) if (
        len(means) and log_y) else None
    for ax, ds in zip(axes[0], datasets):
        for c in sorted((c for c in curves if c["dataset"] == ds),
                        key=lambda c: models.index(c[by])):
            lo = np.clip(c["mean"] - c["ci"], 1e-12, None)
            ax.plot(c["T"], c["mean"], marker="o", ms=3, color=col[c[by]],
                    ls=ls[c["train_set"]], label=f"{labels.run(c['model'])} ({c['train_set']})"
                    if labels.runs else f"{c['train_set']} ({c['model']})")
            ax.fill_between(c["T"], lo if log_y else c["mean"] - c["ci"], c["mean"] + c["ci"],
                            color=col[c[by]], alpha=0.2)
        for label, (ref_curves, style) in refs.items():
            for c in sorted((c for c in ref_curves if c["dataset"] == ds and c[by] in col),
                            key=lambda c: models.index(c[by])):
                ax.plot(c["T"], c["mean"], color=col[c[by]], ls=style, lw=1, alpha=0.8,
                        label=f"{label} ({labels.run(c['model'])})")
        for label, (ref_curves, style, grey) in data_refs.items():
            c = next((c for c in ref_curves if c["dataset"] == ds), None)
            if c is not None:
                ax.plot(c["T"], c["mean"], color=grey, ls=style, lw=1.2, label=label)
        # limits from the means: with few envs (the seen set has 4) the CI band is wide and
        # would otherwise squash the curves
        ax.set(xscale="log", yscale="log" if log_y else "linear", xlabel="context length T",
               ylim=ylim,
               title=_panel_title(ds, curves, labels))
        ax.grid(True, which="both", alpha=0.3)
        _plain_log_ticks(ax, np.concatenate([c["T"] for c in curves if c["dataset"] == ds]))
    label = ylabel or metric_info(metric).label
    axes[0][0].set_ylabel(label, fontsize=9 if len(label) > 40 else None)
    outside = dict(loc="upper left", bbox_to_anchor=(1.02, 1)) if len(models) * len(sets) > 6 \
        else {}
    seen = {}  # every panel's lines in one legend (a model may be missing from the last panel)
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    axes[0][-1].legend(list(seen.values()), list(seen), fontsize=8, **outside,
                       title="run (training set)" if labels.runs else "training set (model)")
    fig.suptitle(title or f"Prediction error ({metric}) vs context (mean, 95% CI over envs)")
    if labels.sets_line(datasets):
        fig.supxlabel("sets: " + labels.sets_line(datasets), fontsize=8, color="0.3")
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_bme(pairs, path: Path) -> None:
    pairs = [p for p in pairs if len(p["bme"]) and not p["seen"].all()]
    if not pairs:
        return
    datasets = _ordered([p["dataset"] for p in pairs], DATASET_ORDER)
    models = _ordered([p["train_set"] for p in pairs], TRAIN_ORDER)
    col = _colours(models)
    fig, axes = plt.subplots(1, len(datasets), figsize=(4.4 * len(datasets), 4.2), squeeze=False)
    for ax, ds in zip(axes[0], datasets):
        lim = []
        for p in (p for p in pairs if p["dataset"] == ds):
            x, y = np.clip(p["bme"], 1e-9, None), p["error"]
            ax.scatter(x, y, s=9, alpha=0.6, color=col[p["train_set"]], label=p["train_set"])
            lim += [x.min(), x.max(), y.min(), y.max()]
        lo, hi = min(lim) / 2, max(lim) * 2
        ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="error = BME")
        ax.set(xscale="log", yscale="log", xlim=(lo, hi), ylim=(lo, hi),
               xlabel="best-matching error (BME)", ylabel="model error at T > 100",
               title=TITLES.get(ds, ds))
        ax.grid(True, which="both", alpha=0.3)
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _fmt(mean, ci):
    return f"{mean:.3g} ± {ci:.2g}"


def table(res, metric: str = "mse", labels: Labels = Labels()) -> str:
    """Mean ± CI per (dataset, training set, model) and range of T; runs and sets by role
    where ``labels`` has them."""
    ranges = ([(0, 0)] if (res["t"][res["metric"] == metric] == 0).any() else []) + RANGES
    cells = {r: error_in_range(res, *r, metric) for r in ranges}
    sets, runs = list(labels.sets), list(labels.runs)
    keys = sorted({k for c in cells.values() for k in c},
                  key=lambda k: (sets.index(k[2]) if k[2] in sets else len(sets),
                                 runs.index(k[0]) if k[0] in runs else len(runs),
                                 k[2] not in DATASET_ORDER,
                                 DATASET_ORDER.index(k[2]) if k[2] in DATASET_ORDER else k[2],
                                 TRAIN_ORDER.index(k[1]) if k[1] in TRAIN_ORDER else 99,
                                 k[1], k[0]))
    head = ["dataset", "training set", "model"] + [
        f"T={a}" if a == b else (f"T={a}-{b}" if b < 10**9 else f"T>={a}") for a, b in ranges]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in keys:
        row = [labels.set(k[2]), k[1], labels.run(k[0])] + [
            _fmt(*cells[r][k][:2]) if k in cells[r] else "" for r in ranges]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def bme_table(pairs) -> str:
    lines = ["| dataset | training set | model | envs | mean BME | mean error T>100 | "
             "fraction of envs with error < BME |", "|---|---|---|---|---|---|---|"]
    for p in pairs:
        if not len(p["bme"]) or p["seen"].all():
            continue
        below = float(np.mean(p["error"] < p["bme"]))
        lines.append(f"| {p['dataset']} | {p['train_set']} | {p['model']} | {len(p['bme'])} | "
                     f"{p['bme'].mean():.3g} | {p['error'].mean():.3g} | {below:.2f} |")
    return "\n".join(lines)


def horizons(res: dict, metric: str) -> list[int]:
    """The rollout horizons k > 1 the results hold for ``metric``."""
    if "k" not in res:
        return []
    return sorted({int(k) for k in np.unique(res["k"][res["metric"] == metric]) if k > 1})


def k_step_figures(res: dict, out: Path, metric: str, labels: Labels = Labels()) -> list[str]:
    """One figure per horizon k > 1 (seen and unseen panels, as the one-step figure) and its
    Markdown; the references that were rolled out too are drawn with it."""
    ks = horizons(res, metric)
    if not ks:
        return []
    k_label = metric_info(metric).k_label
    md = ["## k-step predictions", "",
          f"{k_label or metric}: the autoregressive prediction of o_(T+k) after a "
          "context of T steps, the model's own predictions fed back with the true actions "
          "(docs/metrics.md); mean ± 95% CI over environments. The copy-last reference copies "
          "o_T.", ""]
    present = set(res["metric"].tolist())
    figures = []
    for k in ks:
        refs = {r.legend: (error_vs_context(res, metric=r.name, k=k), r.style)
                for r in references(metric) if r.name in present and k in horizons(res, r.name)}
        name = f"error_vs_context_k{k}.png"
        plot_error_vs_context(error_vs_context(res, metric=metric, k=k), out / name, metric,
                              refs, title=f"{k}-step prediction ({metric}) vs context "
                              "(mean, 95% CI over envs)", ylabel=k_label,
                              labels=labels)
        figures.append(f"![k = {k}]({name})")
    return md + [" ".join(figures), ""]  # one paragraph: side by side where there is room


def built_from(files) -> list[str]:
    """Markdown: the results files, folded (a page of absolute paths would open the report)."""
    dirs = list(dict.fromkeys(str(Path(f).parent) for f in files))
    where = f" in <code>{html.escape(dirs[0])}</code>" if len(dirs) == 1 else ""
    return [f'<details markdown="1"><summary>Built from {len(files)} result '
            f'file{"s" * (len(files) != 1)}{where}</summary>', "",
            *(f"- `{f}`" for f in files), "", "</details>", ""]


def model_names_of(files) -> set[str]:
    """The registered model names behind results files (from their evaluation sidecars)."""
    names = set()
    for f in map(Path, files):
        side = f.with_name(f.name.split(".")[0] + ".json")
        if side.is_file():
            names.add(json.loads(side.read_text()).get("model_name", ""))
    return names


def baseline_note(names: set[str]) -> list[str]:
    """The paper's expectation, stated where the report holds a baseline beside L2World."""
    from l2world.models.base import baseline_names
    found = sorted(set(names) & set(baseline_names()))
    if not found:
        return []
    return [f"Baselines in this report: {', '.join(found)}. The paper's expectation (Sec. 4.2): "
            "they are competitive with L2World at small T and fall behind it as T grows, "
            "because Dreamer's recurrent latent and NWM's 4-frame window cannot use long "
            "context; compare the curves above.", ""]


def report(results, out: str | Path, metric: str | None = None) -> Path:
    """Figures and a Markdown table from results files; ``metric`` None picks the error metric
    the results hold (mse for the world models, tv for the theory lab)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = result_files(results)
    res = read_results(files)
    metric = pick_metric(res, metric)
    curves = error_vs_context(res, metric=metric)
    present = set(res["metric"].tolist())
    refs = {r.legend: (error_vs_context(res, metric=r.name), r.style)
            for r in references(metric) if r.name in present}
    data_refs = {r.legend: (error_vs_context(res, metric=r.name), r.style, r.grey)
                 for r in references(metric, data=True) if r.name in present}
    labels = labels_of(read_roles(results))
    plot_error_vs_context(curves, out / "error_vs_context.png", metric, refs,
                          data_refs=data_refs, labels=labels)
    info = metric_info(metric)
    what = f"{info.about or f'Prediction quality ({info.label})'} after a context of T steps"
    # the maze demo's findings open the page, the headline figure right after them
    findings = findings_section(res, results, metric, [
        r for r in map(read_json, find_results(results)) if r.get("diagnostic") == "shuffle"])
    md = ["# l2world report: prediction error vs context", "", *findings]
    md += ["## Prediction error vs context", ""] if findings else []
    md += [f"{what}; mean ± 95% CI over environments.", "",
           "![error vs context](error_vs_context.png)", "",
           *labels.legend({c["model"]: c["train_set"] for c in curves}),
           table(res, metric, labels), "", *built_from(files)]
    md += baseline_note(model_names_of(files))
    shown = {r.name: r.legend for r in references(metric) + references(metric, data=True)
             if r.name in present}
    if shown:  # the same table again per reference: folded, a click away
        md += [f'<details markdown="1"><summary>The same table for the references: '
               f'{", ".join(shown.values())}</summary>', ""]
        for m, label in shown.items():
            md += [f"Reference: {label} (`{m}`)", "", table(res, m, labels), ""]
        md += ["</details>", ""]
    md += recall_tag_section(res, metric)
    md += paper_tables(res, metric)
    md += k_step_figures(res, out, metric, labels)
    if metric == "mse" and (res["metric"] == "bme").any():  # cart-pole: the simulator's BME
        pairs = bme_pairs(res)
        plot_bme(pairs, out / "bme.png")
        md += ["## Best-matching error (unseen environments)", "",
               "![BME](bme.png)", "", bme_table(pairs), ""]
    md += diagnostic_sections(results, out)
    (out / "report.md").write_text("\n".join(md))
    write_html(out, "\n".join(md), results, files)
    return out / "report.md"
