"""The maze findings (eval.findings): verdicts follow the data, in both directions, and the
report carries them with the controls."""

import numpy as np

from l2world.eval.findings import VERDICTS, findings_section, maze_findings, write_roles
from l2world.eval.results import ResultsWriter, read_results

SETS = {"unseen": "eval-unseen-x", "seen-many": "eval-seen-many", "seen-few": "eval-seen-few"}
ROLES = {"plan": "test", "late": 101, "runs": {"many": "many", "few": "few", "short": "short"},
         "eval_sets": SETS}
T = np.arange(1, 300)


OLD = (T > 150) & (T % 2 == 0)  # targets whose view and action recur 150 steps back


def _write(out, run, dataset, curve, envs, copy=None, restart=None, seed=0, ideal=None,
           recall=None):
    """One results file: per env, metric(t) = curve(t) + small env noise (mse, lower is better);
    ``restart``: mse@w100 = curve(t) + restart (positions t >= 101); ``ideal``: (w100, all),
    the ideal learners' errors; ``recall``: the model's error on OLD targets times this (and
    their recall_lag rows, 150 there, -1 elsewhere)."""
    rng = np.random.default_rng(seed)
    w = ResultsWriter(out / f"{run}__{dataset}__step0000010__seed0.parquet", run, f"{run}-set",
                      dataset, 10, 0)
    for e in range(envs):
        noise = rng.normal(0, 0.002)
        v = curve(T) + noise + rng.normal(0, 0.001, len(T))
        ids = np.full(len(T), f"env{e}")
        if recall is not None:
            v = np.where(OLD, v * recall, v)
            w.add(ids, False, e, T, 1, "recall_lag", np.where(OLD, 150, -1))
        if ideal is not None:
            for name, value in zip(("mse_ideal_w100", "mse_ideal_all"), ideal):
                w.add(ids, False, e, T, 1, name, value + rng.normal(0, 0.001, len(T)))
        w.add(ids, np.zeros(len(T), bool), np.full(len(T), e), T, 1, "mse", v)
        if copy is not None:
            w.add(ids, np.zeros(len(T), bool), np.full(len(T), e), T, 1, "mse_copy_last",
                  np.full(len(T), copy) + noise)
        if restart is not None:
            late = T >= 101
            w.add(ids[late], np.zeros(late.sum(), bool), np.full(late.sum(), e), T[late], 1,
                  "mse@w100", v[late] + restart + rng.normal(0, 0.001, late.sum()))
    w.commit()


def _shuffle(run, dataset, loss):
    return {"diagnostic": "shuffle", "run": run, "dataset": dataset, "rows": [
        {"fraction": 0.5, "T": 100, "moved": 50,
         "loss": {"unseen": {"mean": loss, "ci": 0.001, "n_envs": 8}}}]}


def _paper_like(tmp_path):
    """Results shaped like the paper's maze findings."""
    learns = lambda t: 0.3 - 0.2 * np.minimum(np.log10(t), 2.5) / 2.5  # noqa: E731
    flat = lambda t: 0.28 + 0 * t  # noqa: E731
    short = lambda t: 0.3 - 0.2 * np.minimum(np.log10(t), 2) / 2.5 + (t > 100) * 0.02  # noqa
    _write(tmp_path, "many", SETS["unseen"], learns, 8, copy=0.25, restart=0.03,
           ideal=(0.06, 0.01), recall=0.3)
    _write(tmp_path, "few", SETS["unseen"], flat, 8, seed=1, restart=0.0)
    _write(tmp_path, "short", SETS["unseen"], short, 8, seed=2)
    _write(tmp_path, "many", SETS["seen-few"], lambda t: 0.2 + 0 * t, 4, seed=3)
    _write(tmp_path, "few", SETS["seen-few"], lambda t: 0.05 + 0 * t, 4, seed=4)
    _write(tmp_path, "short", SETS["seen-few"], lambda t: 0.21 + 0 * t, 4, seed=5)
    return [_shuffle("many", SETS["unseen"], 0.05), _shuffle("few", SETS["seen-few"], 0.01)]


def test_every_finding_shown_on_paper_like_results(tmp_path):
    shuffles = _paper_like(tmp_path)
    res = read_results(sorted(tmp_path.glob("*.parquet")))
    rows = maze_findings(res, ROLES, "mse", shuffles)
    assert len(rows) == 11
    assert len({r["check"] for r in rows}) == 11  # no check listed twice
    assert [r["verdict"] for r in rows] == ["shown"] * 11, [(r["finding"], r["measured"])
                                                            for r in rows]
    hc = rows[2 + 1]  # the horizon control, sign turned so that positive = full context better
    assert abs(hc["value"]["mean"] - 0.03) < 0.005
    by = {r["finding"]: r["value"]["mean"] for r in rows}
    assert abs(by["long-memory gain captured"] - 0.03 / 0.05) < 0.05  # of ideal w100 - all
    assert abs(by["recallable-old vs new"] - 0.3) < 0.05  # old / new
    late = T >= 101  # many's error there: the curve, x 0.3 on the old targets
    err = (0.3 - 0.2 * np.minimum(np.log10(T), 2.5) / 2.5) * np.where(OLD, 0.3, 1.0)
    cost = 0.03 / err[late].mean()
    assert abs(by["restart cost"] - cost) < 0.01  # of the full-context error


def test_ablation_row_compares_many_with_the_plain_run(tmp_path):
    _paper_like(tmp_path)
    _write(tmp_path, "plain", SETS["unseen"], lambda t: 0.28 + 0 * t, 8, seed=6)
    res = read_results(sorted(tmp_path.glob("*.parquet")))
    roles = {**ROLES, "runs": {**ROLES["runs"], "plain": "plain"},
             "ablation": ["recall_head=true"]}
    rows = {r["finding"]: r for r in maze_findings(res, roles, "mse", [])}
    row = rows["many vs plain (ablation), unseen"]
    assert row["verdict"] == "shown" and "without recall_head=true" in row["check"]
    assert "many vs plain (ablation), unseen" not in {
        r["finding"] for r in maze_findings(res, ROLES, "mse", [])}  # no plain run: no row


def test_reversed_results_are_not_shown_and_missing_rows_not_measured(tmp_path):
    # the few model now wins on unseen mazes and the many model learns nothing
    flat = lambda t: 0.3 + 0 * t  # noqa: E731
    _write(tmp_path, "many", SETS["unseen"], flat, 8, restart=-0.01, ideal=(0.06, 0.01),
           recall=1.0)
    _write(tmp_path, "few", SETS["unseen"], lambda t: 0.2 + 0 * t, 8, seed=1)
    res = read_results(sorted(tmp_path.glob("*.parquet")))
    rows = {r["finding"]: r for r in maze_findings(res, ROLES, "mse", [])}
    assert {r["verdict"] for r in rows.values()} <= set(VERDICTS)
    # the interval excludes 0 on the wrong side: opposite, not merely not shown
    assert rows["many vs few, unseen"]["verdict"] == "opposite"
    assert rows["old context is used (horizon control)"]["verdict"] == "opposite"
    assert rows["long-memory gain captured"]["verdict"] == "opposite"  # restarting helps
    assert rows["recallable-old vs new"]["verdict"] == "opposite"  # old / new = 1 > 0.5
    assert rows["restart cost"]["verdict"] == "opposite"  # restarting helps: < 10 %
    assert rows["many vs short, unseen"]["verdict"] == "not measured"  # no short results
    assert rows["gain over copy-last rises with T"]["verdict"] == "not measured"  # no copy rows
    assert rows["EL vs ER under shuffling"]["verdict"] == "not measured"
    assert rows["few flat on unseen"]["verdict"] == "not measured"  # few has no restart rows


def test_recall_between_the_floor_and_the_goal_is_not_shown_and_no_references_not_measured(
        tmp_path):
    flat = lambda t: 0.3 + 0 * t  # noqa: E731
    _write(tmp_path, "many", SETS["unseen"], flat, 8, restart=0.0, recall=0.5)
    res = read_results(sorted(tmp_path.glob("*.parquet")))
    rows = {r["finding"]: r for r in maze_findings(res, ROLES, "mse", [])}
    assert rows["recallable-old vs new"]["verdict"] == "not shown"  # 0.5: on the line
    assert rows["long-memory gain captured"]["verdict"] == "not measured"  # no ideal rows
    assert rows["restart cost"]["verdict"] == "opposite"  # 0 %: its interval lies below 10 %
    assert maze_findings(res, ROLES, "psnr", [])[-1]["finding"] == "EL vs ER under shuffling"


def test_report_section_states_what_is_not_shown_beside_the_controls(tmp_path):
    flat = lambda t: 0.3 + 0 * t  # noqa: E731
    _write(tmp_path, "many", SETS["unseen"], flat, 8, restart=0.0)
    res = read_results(sorted(tmp_path.glob("*.parquet")))
    assert findings_section(res, [tmp_path], "mse", []) == []  # no demo-maze.json: no section
    write_roles(tmp_path, {**ROLES, "note": "Run the paper plan on a GPU."})
    md = "\n".join(findings_section(res, [tmp_path], "mse", []))
    assert "do not show the paper's finding" in md and "Run the paper plan on a GPU." in md
    assert "| many | unseen | 100 |" in md  # the horizon control beside the findings, by role
