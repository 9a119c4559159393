"""The report page as a user reads it: the maze demo's findings and headline figure first, runs
and sets called by role with their names in a legend, the result files folded away, panel
titles that do not run into each other; without ``demo-maze.json`` (cart-pole, a user's own
runs) the names stay as they are."""

import re

import numpy as np
import pytest

import l2world.report.report as report_module
from l2world.eval.aggregate import error_vs_context
from l2world.eval.findings import write_roles
from l2world.eval.results import ResultsWriter, read_results
from l2world.report.labels import labels_of, wrap_title
from l2world.report.report import plot_error_vs_context, report

# names as long as the CPU plan's
SETS = {"unseen": "eval-unseen-custom-e256-n15-l1000",
        "seen-many": "eval-seen-custom-e256-n15-l1000",
        "seen-few": "eval-seen-custom-e4-n15-l1000"}
TRAIN = {"many": "custom-e256-n15-l1000-f256000", "few": "custom-e4-n15-l1000-f256000",
         "short": "custom-e256-n15-l100-f256000"}
ROLES = {"plan": "test", "late": 11, "runs": {r: r for r in TRAIN}, "eval_sets": SETS}
T = np.arange(1, 40)


def _results(out):
    rng = np.random.default_rng(0)
    for run, train_set in TRAIN.items():
        for role, ds in SETS.items():
            w = ResultsWriter(out / f"{run}__{ds}__step0000010__seed0.parquet", run, train_set,
                              ds, 10, 0)
            for e in range(4):
                n = len(T)
                args = (np.full(n, f"env{e}"), np.full(n, role != "unseen"), np.full(n, e), T, 1)
                w.add(*args, "mse", 0.3 / np.sqrt(T) + rng.normal(0, 0.01, n))
                w.add(*args, "mse_copy_last", np.full(n, 0.4))
            w.commit()
    return out


@pytest.fixture
def demo_results(tmp_path):
    out = _results(tmp_path / "results")
    write_roles(out, ROLES)
    return out


def _sections(page: str) -> list[str]:
    return re.findall(r"<h2[^>]*>(.*?)</h2>", page)


@pytest.mark.slow
def test_the_demo_page_opens_with_the_findings_then_the_figure_and_folds_the_files(
        demo_results, tmp_path):
    page = report([demo_results], tmp_path / "report").with_suffix(".html").read_text()
    body = page.split('<section id="results">')[1].split("</section>")[0]
    assert _sections(body)[:2] == ["The paper's maze findings at this budget",
                                   "Prediction error vs context"]
    # nothing but the title before the findings, the headline figure before any other table
    assert re.fullmatch(r"\s*<h1[^>]*>[^<]*</h1>\s*", body.split("<h2")[0])
    after = body.split("Prediction error vs context</h2>")[1]
    assert after.index('alt="error vs context"') < after.index("<table>")
    # every result file inside a folded <details>, none outside it
    folded = re.search(r"<details>\s*<summary>Built from 9 result files in <code>(.*?)</code>"
                       r"</summary>(.*?)</details>", body, re.S)
    assert folded and folded.group(1) == str(demo_results)
    assert folded.group(2).count(".parquet") == 9
    assert body.count(".parquet") == 9
    # the horizon-control rows and the reference tables are folded too
    assert "<summary>The same table for the references: copy last frame</summary>" in body


def test_the_demo_page_names_runs_and_sets_by_role_with_a_legend(demo_results, tmp_path):
    md = report([demo_results], tmp_path / "report").read_text()
    legend = md.split("Legend: the runs and evaluation sets by role")[1].split("\n\n")[1]
    for role, name in SETS.items():
        assert f"| evaluation set | {role} |" in legend and f"`{name}`" in legend
    for run, train_set in TRAIN.items():
        assert f"| run | {run} |" in legend and f"`{train_set}`" in legend
    table = md.split(legend)[1].split("\n\n")[1].splitlines()
    assert table[0].startswith("| dataset | training set | model |")
    # rows by role, in the roles' order: unseen first, many first within it
    assert [r.split(" | ")[0][2:] for r in table[2:]] == [s for s in SETS for _ in TRAIN]
    assert [r.split(" | ")[2] for r in table[2:5]] == list(TRAIN)
    assert not any(name in "\n".join(table) for name in SETS.values())


def _drawn(monkeypatch, curves, **kw):
    """The figure plot_error_vs_context draws, kept open."""
    kept = []
    monkeypatch.setattr(report_module.plt, "close", kept.append)
    plot_error_vs_context(curves, kw.pop("path"), "mse", **kw)
    fig = kept[0]
    fig.canvas.draw()
    return fig


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


@pytest.mark.slow
@pytest.mark.parametrize("roles", [ROLES, None])
def test_panel_titles_and_the_legend_do_not_overlap(demo_results, tmp_path, monkeypatch,
                                                    roles):
    curves = error_vs_context(read_results(sorted(demo_results.glob("*.parquet"))), metric="mse")
    fig = _drawn(monkeypatch, curves, path=tmp_path / "f.png", labels=labels_of(roles))
    r = fig.canvas.get_renderer()
    boxes = [ax.title.get_window_extent(r) for ax in fig.axes]
    boxes += [fig.axes[-1].get_legend().get_window_extent(r)]
    assert len(boxes) == 4
    assert not any(_overlap(a, b) for i, a in enumerate(boxes) for b in boxes[i + 1:])
    titles = [ax.get_title() for ax in fig.axes]
    if roles:
        assert titles == ["unseen: new mazes", "seen-many: the many set's mazes",
                          "seen-few: the few set's mazes"]
        assert "unseen = eval-unseen-custom-e256-n15-l1000" in fig.get_supxlabel()
        labels = fig.axes[-1].get_legend().get_texts()
        assert labels[0].get_text() == f"many ({TRAIN['many']})"
    else:  # the set names themselves, wrapped
        assert all(max(map(len, t.splitlines())) <= 34 for t in titles)
        assert {t.splitlines()[0] for t in titles} == set(SETS.values())


def test_without_roles_names_stay_and_the_files_are_still_folded(tmp_path):
    out = _results(tmp_path / "results")
    md = report([out], tmp_path / "report").read_text()
    assert "findings" not in md and "Legend:" not in md
    assert md.startswith("# l2world report: prediction error vs context\n\nOne-step")
    assert f"| {SETS['unseen']} | {TRAIN['many']} | many |" in md
    assert '<details markdown="1"><summary>Built from 9 result files' in md


def test_labels_by_role_and_wrapped_titles():
    lab = labels_of({"runs": {"many": "run-a", "few": "few"}, "eval_sets": {"unseen": "u"}})
    assert lab.run("run-a") == "many (run-a)" and lab.run("few") == "few"
    assert lab.run("dreamer-many") == "dreamer-many" and lab.set("other") == "other"
    assert lab.order(["x", "few", "run-a"], "runs") == ["run-a", "few", "x"]
    assert labels_of(None).legend({}) == []
    assert wrap_title("eval-unseen-custom-e256-n15-l1000 (unseen)").splitlines() == [
        "eval-unseen-custom-e256-n15-l1000", "(unseen)"]
