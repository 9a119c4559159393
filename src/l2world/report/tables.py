"""The paper's tables from long-form results (Markdown): the one-step metric by context length
T, seen | unseen environments side by side, and the k-step metric by T and horizon k.

Every cell is the mean ± 95 % t-interval over environments of each env's mean (``eval.stats``)
at exactly t = T: the evaluated context lengths (those with forked k > 1 rows; without them,
the powers of ten that the one-step rows reach). Seen and unseen follow the rows' ``seen``
flag (is the env in the run's training set), so one row per model gathers all its eval sets.
"""

from __future__ import annotations

import numpy as np

from l2world.data.revisits import OLD_LAG, TAGS
from l2world.eval.aggregate import env_of, groups, select
from l2world.eval.references import LAG, error_by_tag, recall_name
from l2world.eval.stats import env_mean_ci

SPLITS = ((True, "seen"), (False, "unseen"))


def table_contexts(res: dict, metric: str) -> list[int]:
    """The context lengths T the tables show for ``metric``."""
    m = res["metric"] == metric
    if "k" in res and (res["k"][m] > 1).any():
        return sorted({int(t) for t in np.unique(res["t"][m & (res["k"] > 1)])})
    t = np.unique(res["t"][select(res, metric, 1)])
    return [int(T) for T in 10 ** np.arange(0, 7) if T in t]


def table_horizons(res: dict, metric: str) -> list[int]:
    if "k" not in res:
        return [1]
    return sorted({int(k) for k in np.unique(res["k"][res["metric"] == metric]) if k >= 1})


def cells(res: dict, metric: str, contexts, horizons) -> dict:
    """{(model, train_set, seen, T, k): (mean, ci, n_envs)} over environments, all of a
    model's eval sets together."""
    rows_of: dict[tuple, list] = {}
    for k in horizons:
        for (model, train_set, _), rows in groups(res, metric, k):
            t, seen = res["t"][rows], res["seen"][rows].astype(bool)
            for T in contexts:
                for flag, _ in SPLITS:
                    r = rows[(t == T) & (seen == flag)]
                    if len(r):
                        rows_of.setdefault((model, train_set, flag, T, k), []).append(r)
    out = {}
    for key, parts in rows_of.items():
        r = np.concatenate(parts)
        out[key] = env_mean_ci(env_of(res, r), res["value"][r])
    return out


def _fmt(cell) -> str:
    return f"{cell[0]:.3g} ± {cell[1]:.2g}" if cell else ""


def _models(c: dict) -> list[tuple[str, str]]:
    return list(dict.fromkeys((m, s) for m, s, *_ in c))


def one_step_table(c: dict, contexts) -> str:
    head = ["model", "training set"] + [f"{name} T={T}" for _, name in SPLITS for T in contexts]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, s in _models(c):
        row = [m, s] + [_fmt(c.get((m, s, flag, T, 1))) for flag, _ in SPLITS for T in contexts]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def k_step_table(c: dict, contexts, horizons, seen: bool) -> str:
    head = ["model", "training set", "T"] + [f"k={k}" for k in horizons]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, s in _models(c):
        for T in contexts:
            row = [_fmt(c.get((m, s, seen, T, k))) for k in horizons]
            if any(row):
                lines.append("| " + " | ".join([m, s, str(T)] + row) + " |")
    return "\n".join(lines)


def paper_tables(res: dict, metric: str) -> list[str]:
    """Markdown lines: the one-step table by T (seen | unseen) and the k-step tables by T and
    k, one per split that has rows."""
    contexts, horizons = table_contexts(res, metric), table_horizons(res, metric)
    if not contexts:
        return []
    c = cells(res, metric, contexts, horizons)
    md = [f"## One-step {metric} by context length T, seen | unseen environments", "",
          f"{metric} of o_(T+1) after exactly T observed steps; mean ± 95% CI over "
          "environments (each env's trajectories averaged first).", "",
          one_step_table(c, contexts), ""]
    if len(horizons) > 1:
        md += [f"## k-step {metric} by T and k", "",
               f"{metric} of the k-th autoregressive prediction o_(T+k) after T observed steps "
               "(the model's own predictions fed back with the true actions); k = 1 is the "
               "one-step prediction.", ""]
        for flag, name in SPLITS:
            if any(key[2] == flag for key in c):
                md += [f"{name.capitalize()} environments:", "",
                       k_step_table(c, contexts, horizons, flag), ""]
    return md


def recall_tag_section(res: dict, metric: str, t_min: int = 101) -> list[str]:
    """The model's error per recall tag (new / recent / old, ``data.revisits``) beside the
    recall learner's, per (model, set) with ``recall_lag`` rows; [] where none has them. An
    error metric with a recall reference is split as it is (mse on raw sets); PSNR, not an
    error, by the frame sets' pixel MSE."""
    err = "pixel_mse" if metric == "psnr" else metric
    present = set(res["metric"].tolist())
    if LAG not in present or recall_name(err) not in present:
        return []
    rows = []
    for model, _, dataset in [key for key, _ in groups(res, LAG)]:
        mine, ref = (error_by_tag(res, m, model, dataset, t_min) for m in (err, recall_name(err)))
        if mine is None or ref is None:
            continue
        cell = [f"{mine[t]['fraction']:.0%}, {mine[t]['mean']:.3g} ± {mine[t]['ci']:.2g}, "
                f"{ref[t]['mean']:.3g}" for t in TAGS]
        ratio = mine["old"]["mean"] / mine["new"]["mean"] if mine["new"]["mean"] else np.nan
        rows.append(f"| {dataset} | {model} | " + " | ".join(cell) + f" | {ratio:.3g} |")
    if not rows:
        return []
    what = "" if err == "mse" else f" (`{err}`)"
    return [f"## Error by recall tag (T >= {t_min}){what}", "",
          f"Each target o_(T+1) is tagged by the most recent earlier step with the same window "
          f"and action: none (new), within {OLD_LAG} steps (recent), more than {OLD_LAG} steps "
          "back (old); the recall learner predicts what followed that step (copy-last when "
          "new). Mean ± 95% CI over environments; the fraction of targets in each tag; "
          "old / new is the model's ratio of env means (a model that recalls sits far below "
          "1, docs/metrics.md).", "",
          "| set | model | " + " | ".join(f"{t}: share, model, recall learner" for t in TAGS)
          + " | model old / new |", "|---|---|" + "---|" * (len(TAGS) + 1), *rows, ""]
