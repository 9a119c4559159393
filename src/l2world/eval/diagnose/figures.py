"""Drawing and tabulating helpers shared by the diagnostics' own ``plot`` and ``table``
(each in its diagnostic's file): bands with 95 % intervals, one panel per evaluation set,
Markdown tables. Results are the diagnostics' JSON dicts alone."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker as mticker  # noqa: E402
import numpy as np  # noqa: E402

from l2world.report.labels import wrap_title  # noqa: E402

SPLIT_NAMES = ("seen", "unseen")


def label(r: dict) -> str:
    """A result's run as a legend or table entry (run@step; checkpoints: the run)."""
    return f"{r['run']}@{r['step']}" if r["diagnostic"] != "checkpoints" else r["run"]


def save(fig, path) -> None:
    for ax in fig.axes:  # T and w ticks as 1, 10, 100 (not 10^0, ...)
        if ax.get_xscale() == "log":
            ax.xaxis.set_major_formatter(mticker.FuncFormatter(lambda v, _: f"{v:g}"))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def band(ax, x, mean, ci, **kw) -> None:
    x, mean, ci = (np.asarray(v, dtype=float) for v in (x, mean, ci))
    line, = ax.plot(x, mean, marker="o", ms=3, **kw)
    ax.fill_between(x, mean - ci, mean + ci, color=line.get_color(), alpha=0.2)


def log_limits(ax, means) -> None:
    """y limits of a log axis from the curves' means (with few envs the CI band reaches
    below zero and would squash the curves)."""
    m = np.asarray([v for v in means if v is not None and v > 0], dtype=float)
    if len(m):
        ax.set_ylim(m.min() / 1.5, m.max() * 1.5)


def panels(n: int, w: float = 4.6, h: float = 3.6):
    fig, axes = plt.subplots(1, n, figsize=(max(w * n, 6.5), h), squeeze=False)
    return fig, axes[0]


def by_dataset(results) -> dict[str, list]:
    out: dict[str, list] = {}
    for r in results:
        out.setdefault(r["dataset"], []).append(r)
    return out


def loss_panels(results, path, curves, xlabel: str, ylabel: str, title: str) -> None:
    """One panel per dataset, a band per (label, x, mean, ci) of ``curves(result)``."""
    groups = by_dataset(results)
    fig, axes = panels(len(groups))
    for ax, (ds, rs) in zip(axes, groups.items()):
        for r in rs:
            for name, x, mean, ci in curves(r):
                band(ax, x, mean, ci, label=f"{label(r)} {name}")
        ax.axhline(0, color="k", lw=0.8)
        ax.set(xscale="log", xlabel=xlabel, title=wrap_title(ds),
               ylabel=f"{rs[0]['metric']} {ylabel}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{title} (mean, 95% CI over envs)")
    save(fig, path)


def cell(mean, ci) -> str:
    return f"{mean:.3g} ± {ci:.2g}"


def md_table(head, rows) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(map(str, r)) + " |" for r in rows)]
