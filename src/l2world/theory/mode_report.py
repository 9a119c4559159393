"""Outputs of ``l2world theory mode`` (docs/theory-mode.md), built from the summary that
``theory.mode.run_mode`` assembles: the aggregate over training seeds, ``mode.png`` (TV vs t),
``mode_vs_envs.png`` (lambda and end-of-context TV against |E|, every seed shown) and
``report.md``.

Over seeds (``over_seeds``), per |E| and split: the lambdas and verdicts of the seeds, their
mean and a 95% t-interval over seeds (n - 1 degrees of freedom, clipped to [0, 1]; none for one
seed), and the mean distances. The per-model lambda CI (``theory.mode.diagnose``) is a bootstrap over eval
envs; the seed interval is the spread of training, which that CI does not cover.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from l2world.theory.mode import REFERENCES, summarise

VERDICTS = ("ER", "EL", "no ICL")


def seed_interval(x) -> list[float] | None:
    """95% t-interval of the mean of x [n] over seeds, or None for n < 2."""
    from l2world.eval.stats import mean_ci  # here: scipy; keeps `l2world --help` fast

    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        return None
    mean, half = mean_ci(x)
    return [mean - half, mean + half]


def over_seeds(summary: dict) -> dict:
    """{str(|E|): {split: {seeds, lambda, lambda_seeds, lambda_ci_seeds, verdicts,
    distance (mean over seeds)}}} from summary["models"]."""
    out: dict = {}
    models = sorted(summary["models"].values(), key=lambda d: (d["n_envs"], d["train_seed"]))
    for d in models:
        for sp, r in d["diagnosis"].items():
            e = out.setdefault(str(d["n_envs"]), {}).setdefault(sp, {
                "seeds": [], "lambda_seeds": [], "verdicts": [], "_dist": []})
            e["seeds"].append(d["train_seed"])
            e["lambda_seeds"].append(r["lambda"])
            e["verdicts"].append(r["verdict"])
            e["_dist"].append(r["distance"])
    for splits in out.values():
        for e in splits.values():
            dists = e.pop("_dist")
            e["lambda"] = float(np.mean(e["lambda_seeds"]))
            ci = seed_interval(e["lambda_seeds"])     # lambda lives in [0, 1]
            e["lambda_ci_seeds"] = None if ci is None else np.clip(ci, 0, 1).tolist()
            e["distance"] = {k: float(np.mean([x[k] for x in dists])) for k in dists[0]}
    return out


def _first_seed_models(all_curves: dict, summary: dict) -> dict:
    """The curves of each |E|'s lowest training seed (one row per |E| in mode.png)."""
    first = {}
    for name, d in sorted(summary["models"].items(), key=lambda x: x[1]["train_seed"]):
        first.setdefault(d["n_envs"], name)
    return {n: all_curves[n] for n in summary["models"] if n in first.values()}


def plot(all_curves: dict, edges: np.ndarray, path: Path) -> Path:
    """TV vs t per model (rows), seen and unseen panels, the references dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.sqrt(np.maximum(edges[:-1], 0.5) * np.maximum(edges[1:] - 1, 0.5))
    names = list(all_curves)
    fig, axes = plt.subplots(len(names), 2, figsize=(9, 3.2 * len(names)), squeeze=False)
    styles = {"model": ("k", "-"), "prior": ("tab:gray", ":"),
              "ER-argmax": ("tab:orange", ":"),
              "ER-bayes": ("tab:red", "--"), "EL-counts": ("tab:cyan", ":"),
              "EL-bayes": ("tab:blue", "--")}
    for row, name in zip(axes, names):
        summ = summarise(all_curves[name])
        for ax, sp in zip(row, ("seen", "unseen")):
            for k, (c, ls) in styles.items():
                if sp not in summ.get(k, {}):
                    continue
                mu, ci = np.array(summ[k][sp]["mean"]), np.array(summ[k][sp]["ci"])
                ax.plot(x, mu, color=c, ls=ls, label=name if k == "model" else k)
                ax.fill_between(x, np.maximum(mu - ci, 1e-3), mu + ci, color=c, alpha=0.15)
            ax.set(xscale="log", yscale="log", xlabel="context length t",
                   ylabel="TV", title=f"{name}: {sp} envs")
            ax.set_ylim(bottom=max(ax.get_ylim()[0], 3e-3))   # ideal ER on seen envs -> 0
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_vs_envs(summary: dict, path: Path) -> Path | None:
    """Against |E|: lambda (each seed a dot, the seed mean a line with its 95% t-interval
    over seeds, or the bootstrap CI over envs where there is one seed), and the last-bin TV
    of every seed's model and of the references (the same for every seed), seen and unseen.
    None if fewer than two |E|."""
    by = summary["by_envs"]
    if len(by) < 2:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    E = np.array(sorted(int(e) for e in by))
    models = list(summary["models"].values())
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for sp, c, dx in (("seen", "tab:green", 0.94), ("unseen", "tab:purple", 1.06)):
        rows = [by[str(e)][sp] for e in E]
        for e, r in zip(E, rows):
            axes[0].scatter(np.full(len(r["lambda_seeds"]), e * dx), r["lambda_seeds"],
                            color=c, s=14, alpha=0.6, lw=0)
        lam = np.array([r["lambda"] for r in rows])
        ci = [r["lambda_ci_seeds"] for r in rows]
        if any(x is None for x in ci):             # one seed: the bootstrap CI over envs
            ci = [next(d["diagnosis"][sp]["lambda_ci"] for d in models if d["n_envs"] == e)
                  for e in E]
        ci = np.clip(np.array(ci), 0, 1)
        n = sorted({len(r["lambda_seeds"]) for r in rows})
        n = f"{n[0]}" if len(n) == 1 else f"{n[0]}-{n[-1]}"
        axes[0].errorbar(E * dx, lam, yerr=[lam - ci[:, 0], ci[:, 1] - lam], color=c,
                         marker="o", capsize=3, label=f"{sp} (mean of {n} seeds)")
    axes[0].set(xscale="log", ylim=(-0.05, 1.05), xlabel="|E| (training envs)",
                ylabel="lambda (0 = ER, 1 = EL)", title="mode of the trained model")
    axes[0].legend(fontsize=8)
    styles = {"ER-bayes": ("tab:red", "--", "s"), "EL-bayes": ("tab:blue", "--", "^"),
              "prior": ("tab:gray", ":", "x")}
    last = models[0]["bins"][-2:]
    for ax, sp in zip(axes[1:], ("seen", "unseen")):
        ref = {int(d["n_envs"]): d for d in sorted(models, key=lambda d: -d["train_seed"])}
        for k, (c, ls, mk) in styles.items():
            ax.plot(E, [ref[e]["curves"][k][sp]["mean"][-1] for e in E], color=c, ls=ls,
                    marker=mk, label=k)
        y = [d["curves"]["model"][sp]["mean"][-1] for d in models]
        ax.scatter([d["n_envs"] for d in models], y, color="k", s=14, alpha=0.6, lw=0,
                   label="trained model, each seed")
        ax.plot(E, [np.mean([d["curves"]["model"][sp]["mean"][-1] for d in models
                             if d["n_envs"] == e]) for e in E], color="k", label="seed mean")
        ax.set(xscale="log", xlabel="|E| (training envs)", ylabel=f"TV at t in [{last[0]}, "
               f"{last[1]})", title=f"{sp} envs, end of context")
        ax.legend(fontsize=7)
    for ax in axes:
        ax.set_xticks(E, [str(e) for e in E])
        ax.minorticks_off()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt_ci(ci) -> str:
    return "-" if ci is None else f"[{ci[0]:.2f}, {ci[1]:.2f}]"


def report_md(summary: dict, command: str) -> str:
    lines = ["# Which mode is the trained model in?", "",
             f"Command: `{command}`", "",
             "lambda: model_TV(t) ~ lambda EL-bayes + (1 - lambda) ER-bayes (linear least "
             "squares over log bins of t; 95% bootstrap CI over envs). Distances: RMS over bins "
             "of model minus reference curve; prior = the context-free mean of the training "
             "envs. Verdict: `no ICL` where d(prior) < both d(ER-bayes) and d(EL-bayes) (the "
             "model ignores its context; its lambda means nothing), else the nearer of ER "
             "(ER-bayes) and EL (EL-bayes).", "",
             "| model | envs | lambda | 95% CI | d(ER-argmax) | d(ER-bayes) | d(EL-counts) "
             "| d(EL-bayes) | d(prior) | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, d in summary["models"].items():
        for sp, r in d["diagnosis"].items():
            dd = r["distance"]
            lines.append(f"| {name} | {sp} ({r['n_envs_eval']}) | {r['lambda']:.2f} | "
                         f"{_fmt_ci(r['lambda_ci'])} | "
                         + " | ".join(f"{dd[k]:.3f}" for k in REFERENCES)
                         + f" | {r['verdict']} |")
    if any(len(s["lambda_seeds"]) > 1 for d in summary["by_envs"].values() for s in d.values()):
        lines += ["", "Over training seeds (same family and eval trajectories; CI: 95% "
                  "t-interval over seeds; distances: seed means):", "",
                  "| \\|E\\| | envs | seeds | lambda per seed | mean | 95% CI (seeds) "
                  "| d(ER-bayes) | d(EL-bayes) | d(prior) | verdicts |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for e in sorted(summary["by_envs"], key=int):
            for sp, r in summary["by_envs"][e].items():
                dd, v = r["distance"], r["verdicts"]
                counts = ", ".join(f"{k} x{v.count(k)}" for k in VERDICTS if k in v)
                lines.append(f"| {e} | {sp} | {len(v)} | "
                             + ", ".join(f"{x:.2f}" for x in r["lambda_seeds"])
                             + f" | {r['lambda']:.2f} | {_fmt_ci(r['lambda_ci_seeds'])} | "
                             f"{dd['ER-bayes']:.3f} | {dd['EL-bayes']:.3f} | "
                             f"{dd['prior']:.3f} | {counts} |")
    lines += ["", "Final training loss: " + ", ".join(
        f"{n} {d['final_loss']:.4f}" for n, d in summary["models"].items()),
        "", f"Seconds: {summary['seconds']:.1f}", "", "![TV vs t](mode.png)", ""]
    if len(summary["by_envs"]) > 1:
        lines += ["![lambda and TV vs |E|](mode_vs_envs.png)", ""]
    return "\n".join(lines)


def write(summary: dict, all_curves: dict, out: Path) -> None:
    """mode.png, mode_vs_envs.png (two or more |E|) and report.md in out."""
    out = Path(out)
    edges = np.array(next(iter(summary["models"].values()))["bins"])
    plot(_first_seed_models(all_curves, summary), edges, out / "mode.png")
    plot_vs_envs(summary, out / "mode_vs_envs.png")
    (out / "report.md").write_text(report_md(summary, summary["command"]))
