"""``l2world demo`` end to end at the tiniest scale: the report's numbers are the results'."""

import re
from collections import defaultdict

import pyarrow.parquet as pq
import pytest

from l2world.cli import main
from l2world.demo import EVAL_SETS, TRAIN_SETS
from l2world.report.report import RANGES

pytestmark = pytest.mark.slow  # ~90 s: the 8k-env model's BME search dominates


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--out", str(out), "--scale", "0.002", "--eval-scale", "0.01",
                 "--preset", "cartpole", "tiny", "--workers", "1", "--no-progress"]) == 0
    return out


def results_rows(path):
    """[(env_id, t, metric, value)] of the one-step and per-env rows (k = 1, -1) of one
    results file, read with pyarrow alone."""
    t = pq.read_table(path).to_pydict()
    return [(e, tt, m, v) for e, tt, k, m, v in zip(t["env_id"], t["t"], t["k"], t["metric"],
                                                    t["value"]) if k in (1, -1)]


def results_file(out, model, dataset):
    (path,) = (out / "results").glob(f"{model}__{dataset}__step*__seed0.parquet")
    return path


def mean_over_envs(rows, lo, hi):
    """Mean over environments of each env's mean mse for lo <= t <= hi (docs/metrics.md)."""
    per_env = defaultdict(list)
    for env, t, metric, value in rows:
        if metric == "mse" and lo <= t <= hi:
            per_env[env].append(value)
    return sum(sum(v) / len(v) for v in per_env.values()) / len(per_env)


def report_table(md):
    """{(dataset, training set): [mean per T range]} from the report's error table."""
    cells = {}
    for line in md.split("## Best-matching error")[0].splitlines():
        parts = [p.strip() for p in line.strip("|").split("|")]
        if len(parts) == 3 + len(RANGES) and parts[0] in EVAL_SETS:
            cells[parts[0], parts[1]] = [float(c.split(" ± ")[0]) for c in parts[3:]]
    return cells


def test_report_numbers_are_recomputed_from_the_results_files(demo_out):
    md = (demo_out / "report" / "report.md").read_text()
    files = sorted((demo_out / "results").glob("*.parquet"))
    assert files == sorted(results_file(demo_out, m, d) for m in TRAIN_SETS for d in EVAL_SETS)
    folded = md.split("<summary>Built from", 1)[1].split("</details>", 1)[0]
    built_from = re.findall(r"`([^`]+\.parquet)`", folded)
    assert sorted(built_from) == [str(f) for f in files]
    table = report_table(md)
    assert set(table) == {(d, m) for m in TRAIN_SETS for d in EVAL_SETS}
    for f in files:
        model, dataset = f.name.split("__")[:2]
        rows = results_rows(f)
        for (lo, hi), shown in zip(RANGES, table[dataset, model]):
            assert shown == pytest.approx(mean_over_envs(rows, lo, hi), rel=5e-3), \
                (f.name, lo, hi)


def test_bme_table_is_the_mean_of_the_bme_rows(demo_out):
    """One row per (eval set, model) with an env unseen in training: all but 4-envs on its own
    four environments."""
    md = (demo_out / "report" / "report.md").read_text()
    bme_rows = [l for l in md.split("## Best-matching error")[1].splitlines()
                if l.startswith("| eval-")]
    assert {tuple(p.strip() for p in l.strip("|").split("|")[:2]) for l in bme_rows} == \
        {(d, m) for m in TRAIN_SETS for d in EVAL_SETS} - {("eval-seen-4envs", "4-envs")}
    for line in bme_rows:
        dataset, train_set, model, envs, mean_bme = (p.strip() for p in
                                                     line.strip("|").split("|")[:5])
        rows = results_rows(results_file(demo_out, model, dataset))
        bme = [v for _, _, metric, v in rows if metric == "bme"]
        assert int(envs) == len(bme)
        assert float(mean_bme) == pytest.approx(sum(bme) / len(bme), rel=5e-3)


def test_diagnostics_stage_fills_the_report(demo_out):
    """Every diagnostic of the demo ran or said why it could not at this scale, and the ones
    that ran have their section in the report (and the page)."""
    from l2world.demo import DIAGNOSTICS
    done = (demo_out / "diagnostics" / "done.txt").read_text().splitlines()
    assert done and len(done) == len(set(done)) <= len(DIAGNOSTICS)
    md = (demo_out / "report" / "report.md").read_text()
    html = (demo_out / "report" / "report.html").read_text()
    for kind in {d.split()[0] for d in done}:
        assert f"## Diagnostic: {kind}" in md, kind
    assert "Diagnostic: shuffle" in html and "Diagnostic: horizon" in html
