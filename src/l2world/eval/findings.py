"""The paper's maze findings (Sec. 4.2, Fig. 5-7) as checks over evaluation results, each with
its measurement, a 95 % CI and a verdict: ``l2world demo maze`` writes ``demo-maze.json`` (which
run and which evaluation set plays which role) beside its results, and ``l2world report`` turns
that into a findings table next to the controls (the horizon control and copy-last).

Roles: runs "many" (many mazes, long trajectories), "few" (a few mazes, long), "short" (the
many mazes, short trajectories; all three with the same number of frames); evaluation sets
"unseen" (new mazes), "seen-few" (the few set's mazes). Each comparison pairs environments: the
same evaluation trajectories go through every model, so per environment the difference of the
two models' mean metric over the positions in range is taken first, then the mean and 95 %
t-interval over environments (``eval.stats``). A finding is "shown" when the interval excludes
0 on the paper's side, "opposite" when it excludes 0 on the other side, "not shown" otherwise,
"not measured" when the results lack its rows.

The findings (paper -> check):
1. many-env long training is best on unseen mazes, and long trajectories beat short ones at
   large T -> many beats few, and short, at T >= late (one row each);
2. its gain over copy-last keeps rising with T -> (copy - model) at T >= late exceeds the same
   at T in [2, 10] (per env, paired);
3. old context is used -> the horizon control: full context beats the model restarted w steps
   back, for the largest w evaluated;
4. the few-env model is best on its own mazes -> few beats many and short on seen-few at T >= late
   (paired per trajectory: those mazes are a fixed handful, the claim is about them);
5. ... and flat on unseen ones -> on unseen mazes, the horizon control's gain (full context
   against the model restarted w steps back, the largest w) is smaller for few than for many
   (paired per env); a trend of the error over T would mix the state's warm-up into it;
6. (folded into 1: many vs short at T >= late is that check);
7. the EL model loses more under context shuffling than the ER model -> the shuffle loss of
   many on unseen mazes exceeds that of few on its seen mazes, at the largest shuffled T (the
   two are different sets, so the interval is the unpaired sqrt(ci_a^2 + ci_b^2)).

Against the top-down rung's ideal learners (``eval.references``, MSE only; not in the paper):
8. the model captures the long-memory gain that the task offers -> (many restarted w back -
   many) / (ideal at w - ideal with all memory), w the largest restart window that has an ideal
   learner (100), many on unseen mazes at t >= late: a ratio of env means with its paired
   delta-method interval (``_ratio``); shown when it excludes 0 (1 is all that memory allows);
9. it recalls what it saw long ago -> its error on recallable-old targets (the same window and
   action more than 100 steps back, ``data.revisits``) at most 0.5 x its error on new ones,
   many on unseen mazes at t >= late: old / new as a ratio of env means, shown when the
   interval lies below 0.5 (a model that does not recall sits near 0.9: recallable views are
   also easier ones).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from l2world.eval.control import horizon_control
from l2world.eval.metrics import copy_last, metric_info
from l2world.eval.references import error_by_tag, ideal_name
from l2world.eval.results import ResultsError
from l2world.eval.stats import mean_ci, per_env_mean

DEMO_FILE = "demo-maze.json"
VERDICTS = ("shown", "not shown", "opposite", "not measured")
RECALL_RATIO = 0.5  # finding 9: old / new error at most this
RESTART_COST = 0.10  # issue 18's bar: restarting 100 steps back costs at least this of the error


def read_roles(results) -> dict | None:
    """The ``demo-maze.json`` in the first results directory that holds one, else None."""
    for p in map(Path, results):
        f = (p if p.is_dir() else p.parent) / DEMO_FILE
        if f.exists():
            return json.loads(f.read_text())
    return None


def write_roles(results_dir: Path, roles: dict) -> Path:
    from l2world.data.format import write_json_atomic
    path = Path(results_dir) / DEMO_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, roles)
    return path


def _env_means(res: dict, model: str, dataset: str, metric: str, t_lo: int, t_hi: int,
               unit: str = "env_id"):
    """{env: mean metric over k = 1 rows with t in [t_lo, t_hi]} of one run on one set
    (``unit="trajectory"``: per trajectory instead)."""
    sel = ((res["model"] == model) & (res["dataset"] == dataset) & (res["metric"] == metric)
           & (res["k"] == 1) & (res["t"] >= t_lo) & (res["t"] <= t_hi))
    if not sel.any():
        return {}
    envs, means = per_env_mean(res[unit][sel], res["value"][sel])
    return dict(zip(envs.tolist(), means.tolist()))


def _paired(a: dict, b: dict, sign: float) -> tuple[float, float, int] | None:
    """sign * (a - b) per common env: (mean, ci, n_envs); None without two common envs."""
    common = sorted(set(a) & set(b))
    if len(common) < 2:
        return None
    d = sign * (np.array([a[e] for e in common]) - np.array([b[e] for e in common]))
    mean, ci = mean_ci(d)
    return mean, ci, len(common)


def _ratio(num: dict, den: dict) -> tuple[float, float, int] | None:
    """mean(num) / mean(den) over the common envs, and the half-width of its paired 95 %
    interval by the delta method (the t-interval of num_e - R den_e, over mean(den))."""
    common = sorted(set(num) & set(den))
    a, b = (np.array([d[e] for e in common]) for d in (num, den))
    if len(common) < 2 or b.mean() == 0:
        return None
    r = a.mean() / b.mean()
    return float(r), mean_ci(a - r * b)[1] / abs(b.mean()), len(common)


def _row(finding: str, paper: str, check: str, m, measured: str, signed=None) -> dict:
    """One findings row; ``signed``: m as the verdict reads it (> 0: the paper's side), if
    not m itself."""
    return {"finding": finding, "paper": paper, "check": check, "measured": measured,
            "verdict": _verdict(m if signed is None else signed),
            "value": None if m is None else {"mean": m[0], "ci": m[1], "n_envs": m[2]}}


def _verdict(m) -> str:
    """m = (mean, ci, n) signed so that > 0 is the paper's direction (VERDICTS)."""
    if m is None:
        return "not measured"
    mean, ci = m[0], m[1]
    if not np.isfinite(ci):
        return "not shown"
    return "shown" if mean - ci > 0 else "opposite" if mean + ci < 0 else "not shown"


def _fmt(m, unit: str, of: str = "envs") -> str:
    if m is None:
        return "-"
    return f"{m[0]:+.4g} ± {m[1]:.2g} {unit} ({m[2]} {of})"


def _shuffle_loss(shuffles: list[dict], run: str, dataset: str):
    """(T, fraction, mean, ci, n_envs) of the largest T and fraction of one shuffle result."""
    for r in shuffles:
        if r["run"] == run and r["dataset"] == dataset:
            rows = [x for x in r["rows"] if x["moved"]]
            if not rows:
                return None
            top = max(rows, key=lambda x: (x["T"], x["fraction"]))
            split = next(iter(top["loss"].values()))
            return top["T"], top["fraction"], split["mean"], split["ci"], split["n_envs"]
    return None


def maze_findings(res: dict, roles: dict, metric: str, shuffles: list[dict] = ()) -> list[dict]:
    """One row per finding: {finding, paper, check, measured, verdict} (module docstring)."""
    runs, sets = roles["runs"], roles["eval_sets"]
    late, t_max = int(roles.get("late", 101)), int(res["t"].max()) if len(res["t"]) else 0
    info = metric_info(metric)
    sign, unit = info.sign, info.unit or metric  # sign * (a - b) > 0: a is better

    def late_of(run, ds, m=metric, unit="env_id"):
        return _env_means(res, runs.get(run, ""), sets.get(ds, ""), m, late, t_max, unit)

    def early_of(run, ds, m=metric):
        return _env_means(res, runs.get(run, ""), sets.get(ds, ""), m, 2, 10)

    rows = []

    def add(finding, paper, check, m):
        of = "trajectories" if "per trajectory" in check else "envs"
        rows.append(_row(finding, paper, check, m, _fmt(m, unit, of)))

    many_u, few_u, short_u = (late_of(r, "unseen") for r in ("many", "few", "short"))
    add("many vs few, unseen", "many-env training is best on unseen mazes",
        f"many better than few, T >= {late}", _paired(many_u, few_u, sign))
    add("many vs short, unseen", "many-env long-trajectory training is best on unseen mazes; "
        "long trajectories beat short ones at large T",
        f"many (long) better than short, T >= {late}", _paired(many_u, short_u, sign))
    copy = copy_last(metric)
    gain_late = gain_early = None
    if copy:
        c_late, c_early = late_of("many", "unseen", copy), early_of("many", "unseen", copy)
        gl = {e: sign * (v - c_late[e]) for e, v in many_u.items() if e in c_late}
        m_early = early_of("many", "unseen")
        ge = {e: sign * (v - c_early[e]) for e, v in m_early.items() if e in c_early}
        gain_late, gain_early = gl, ge
    add("gain over copy-last rises with T", "many's gain over copy-last keeps rising with T",
        f"gain over copy-last at T >= {late} minus the same at T in [2, 10], many, unseen",
        _paired(gain_late, gain_early, 1.0) if gain_late else None)
    def horizon(run):
        """Horizon-control rows of ``run`` on the unseen set ([] without restart rows)."""
        if not any(str(m).startswith(f"{metric}@w") for m in set(res["metric"].tolist())):
            return []
        keep = (res["model"] == runs.get(run, "")) & (res["dataset"] == sets.get("unseen", ""))
        sub = {k: v[keep] for k, v in res.items()}
        return horizon_control(sub, metric) if len(sub["t"]) else []

    hc = horizon("many")
    top = max(hc, key=lambda r: r["w"]) if hc else None
    add("old context is used (horizon control)",
        "the horizon control shows that old context is used",
        f"full context better than restarted {top['w'] if top else 'w'} steps back, many, "
        "unseen", None if top is None else (sign * top["mean"], top["ci"], top["n_envs"]))
    # the few set's mazes are a fixed handful (4 in the CPU plan), not a sample of mazes: the
    # claim is about these mazes, so their trajectories are the unit here
    many_f, few_f, short_f = (late_of(r, "seen-few", unit="trajectory")
                              for r in ("many", "few", "short"))
    add("few vs many, few's mazes", "the few-env model is best on its own mazes",
        f"few better than many on seen-few, T >= {late}, paired per trajectory",
        _paired(few_f, many_f, sign))
    add("few vs short, few's mazes", "the few-env model is best on its own mazes",
        f"few better than short on seen-few, T >= {late}, paired per trajectory",
        _paired(few_f, short_f, sign))
    # "flat": what context older than w is worth to the few model on unseen mazes, against the
    # many model on the same mazes (the horizon control; a trend of the error over T would mix
    # the state's warm-up into it, which is why the control exists)
    few_hc = {r["w"]: r for r in horizon("few")}
    m = None
    if top is not None and top["w"] in few_hc:
        a = {e: sign * v for e, v in top["per_env"].items()}
        b = {e: sign * v for e, v in few_hc[top["w"]]["per_env"].items()}
        m = _paired(a, b, 1.0)
    add("few flat on unseen", "the few-env model is flat on unseen mazes",
        f"gain of the full context over the model restarted {top['w'] if top else 'w'} steps "
        "back on unseen mazes: many's minus few's", m)
    if "plain" in runs:  # the ablation: the same model and budget without the plan's levers
        levers = " ".join(roles.get("ablation", ())) or "its levers"
        add("many vs plain (ablation), unseen", "(not in the paper) the levers are what helps",
            f"many better than the same model without {levers}, T >= {late}",
            _paired(many_u, late_of("plain", "unseen"), sign))
    el = _shuffle_loss(list(shuffles), runs.get("many", ""), sets.get("unseen", ""))
    er = _shuffle_loss(list(shuffles), runs.get("few", ""), sets.get("seen-few", ""))
    m = None
    if el and er:
        m = (el[2] - er[2], float(np.hypot(el[3], er[3])), min(el[4], er[4]))
    add("EL vs ER under shuffling", "the EL model loses more under context shuffling than ER",
        "shuffle loss, many on unseen minus few on seen-few"
        + (f", T = {el[0]}, {el[1]:.0%} moved" if el else ""), m)
    if metric == "mse":
        rows += _reference_rows(res, runs.get("many", ""), sets.get("unseen", ""), hc, late,
                                t_max)
    return rows


def _restart_row(res: dict, model: str, dataset: str, hc: list[dict], late: int,
                 t_max: int) -> dict:
    """What old context is worth to the many model, relative to its error: issue 18's bar."""
    m = top = None
    if hc:
        top = max(hc, key=lambda r: r["w"])
        cost = {e: -v for e, v in top["per_env"].items()}
        m = _ratio(cost, _env_means(res, model, dataset, "mse", late, t_max))
    w = top["w"] if top else "w"
    return _row("restart cost", "(not in the paper) old context is worth much",
                f"(many restarted {w} back - many) / many >= {RESTART_COST:.0%}, "
                f"unseen, T >= {late}", m,
                "-" if m is None else f"{m[0]:.1%} ± {m[1]:.1%} ({m[2]} envs)",
                None if m is None else (m[0] - RESTART_COST, *m[1:]))


def _reference_rows(res: dict, model: str, dataset: str, hc: list[dict], late: int,
                    t_max: int) -> list[dict]:
    """Findings 8 and 9 (module docstring): the many model against the ideal learners."""
    have, hc_all = set(res["metric"].tolist()), hc
    hc = [r for r in hc if ideal_name(r["w"]) in have and ideal_name(None) in have]
    m = w = None
    if hc:
        w = max(r["w"] for r in hc)
        gain = {e: -v for e, v in next(r for r in hc if r["w"] == w)["per_env"].items()}
        ideal = {k: _env_means(res, model, dataset, ideal_name(k), late, t_max)
                 for k in (w, None)}
        m = _ratio(gain, {e: v - ideal[None][e] for e, v in ideal[w].items()
                          if e in ideal[None]})
    rows = [_restart_row(res, model, dataset, hc_all, late, t_max)]
    rows += [_row("long-memory gain captured",
                 "(not in the paper) the model uses what old context can give",
                 f"(many restarted {w or 'w'} back - many) / (ideal learner with memory "
                 f"{w or 'w'} - with all), many, unseen, T >= {late}", m,
                 "-" if m is None else f"{m[0]:.3g} ± {m[1]:.2g} of the gain ({m[2]} envs)")]
    tags = error_by_tag(res, "mse", model, dataset, late)
    m = None if tags is None else _ratio(tags["old"]["per_env"], tags["new"]["per_env"])
    rows.append(_row("recallable-old vs new",
                     "(not in the paper) the model recalls views seen long ago",
                     f"error on recallable-old targets (same view and action > 100 steps back) "
                     f"<= {RECALL_RATIO} x on new ones, many, unseen, T >= {late}", m,
                     "-" if m is None else f"old / new = {m[0]:.3g} ± {m[1]:.2g} ({m[2]} envs)",
                     None if m is None else (RECALL_RATIO - m[0], *m[1:])))
    return rows


def findings_markdown(rows: list[dict], roles: dict, metric: str) -> list[str]:
    """The report's section: the table, the horizon control of every run, and what it means."""
    md = ["## The paper's maze findings at this budget", "",
          f"Plan `{roles.get('plan', '?')}`, metric `{metric}`"
          f" ({'higher' if metric_info(metric).higher_is_better else 'lower'} is better); every "
          "interval is a 95% t-interval over environments of paired per-environment "
          "differences (eval/findings.py). Positive = the paper's direction; \"opposite\": "
          "the interval excludes 0 on the other side. Rows against the ideal learners "
          "(top-down sets) are ratios of env means with their paired delta-method interval.",
          "",
          "| finding | check | measured | verdict |", "|---|---|---|---|"]
    md += [f"| {r['paper']} | {r['check']} | {r['measured']} | **{r['verdict']}** |"
           for r in rows]
    missing = [r for r in rows if r["verdict"] != "shown"]
    names = [r["finding"] + (" (opposite)" if r["verdict"] == "opposite" else "")
             for r in missing]
    md += [""]
    if missing:
        md += [f"**At this budget {len(missing)} of {len(rows)} checks do not show the paper's "
               f"finding** ({', '.join(names)}). "
               + roles.get("note", "The larger preset (`l2world demo maze --plan paper`) is "
                           "the one to run on a GPU.")]
    else:
        md += ["Every check shows the paper's direction at this budget."]
    md += ["", "The controls beside them: copy-last (the dotted line of the error-vs-context "
           "figure) and the horizon control of every run (the model with its full context "
           "against the same model restarted w steps back; gain > 0: the full context is "
           "better), folded below.", "",
           # folded: a row per run, set and w would push the headline figure off the screen
           '<details markdown="1"><summary>The horizon control of every run</summary>', "",
           "| run | set | w | full | restarted | gain of the full context |",
           "|---|---|---|---|---|---|"]
    sign = metric_info(metric).sign
    set_role = {name: role for role, name in roles.get("eval_sets", {}).items()}
    for r in roles.get("_horizon", []):
        md.append(f"| {r['model']} | {set_role.get(r['dataset'], r['dataset'])} | {r['w']} | "
                  f"{r['full']:.4g} | {r['restarted']:.4g} | "
                  f"{sign * r['mean']:+.3g} ± {r['ci']:.2g} |")
    return md + ["", "</details>", ""]


def findings_section(res: dict, results, metric: str, shuffles: list[dict]) -> list[str]:
    """Markdown lines for ``l2world report``: [] when no ``demo-maze.json`` is among results."""
    roles = read_roles(results)
    if roles is None:
        return []
    rows = maze_findings(res, roles, metric, shuffles)
    try:
        hc = horizon_control(res, metric)
    except ResultsError:  # restart rows without their full-context rows
        hc = []
    return findings_markdown(rows, {**roles, "_horizon": hc}, metric)
