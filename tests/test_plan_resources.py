"""`l2world demo maze --dry-run`: the resource plan of every plan, its disk figures against what
the tiny plan writes, and the disk refusal (one line, exit 2, nothing written)."""

import json
import shutil
import subprocess
import sys
from collections import namedtuple
from pathlib import Path

import pytest

from l2world import demo_maze as dm
from l2world import plan_resources as pr

REPO = Path(__file__).resolve().parents[1]


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "l2world.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


@pytest.mark.slow
@pytest.mark.parametrize("plan", ["tiny", "cpu"])
def test_dry_run_cli_prints_every_stage_and_writes_json(tmp_path, plan):
    js = tmp_path / "plan.json"
    r = _cli("demo", "maze", "--plan", plan, "--dry-run", "--out", str(tmp_path / "demo"),
             "--json", str(js))
    assert r.returncode == 0, r.stderr
    doc = json.loads(js.read_text())
    names = [s["name"] for s in doc["stages"]]
    for k in ("many", "few", "short", "unseen", "seen-many", "seen-few", "homogeneous"):
        assert f"generate {k}" in names
    for k in ("many", "few", "short"):
        assert f"train {k}" in names
        assert f"evaluate {k} on unseen" in names
    assert names[-1] == "report"
    for n in names:
        assert n in r.stdout
    for s in doc["stages"]:
        assert s["disk_stored"] >= 0 and s["seconds"] >= 0 and s["ram"] > 0 and s["sources"]
        for src in s["sources"]:
            for key in src.split(", "):
                assert key in doc["figures"] and doc["figures"][key]["source"]
    assert doc["device"] == "cpu" and doc["total_s"] > 0
    assert not (tmp_path / "demo").exists()  # a dry run writes nothing there


@pytest.mark.parametrize("plan", sorted(dm.PLANS))
def test_every_plan_has_a_disk_plan(plan):
    stages, facts = pr.plan_stages(plan, timing=False)
    assert [s.kind for s in stages][:7] == ["generate"] * 7
    compressed = dm.PLANS[plan].frame_store != "raw"  # tests/data/test_frame_store.py
    assert all(s.disk_raw == s.disk_stored > 0 for s in stages
               if not (compressed and s.kind == "generate"))
    if dm.PLANS[plan].view != "topdown-raw":
        assert {"vae", "encode"} <= {s.kind for s in stages}


def test_paper_plan_is_a_gpu_plan():
    stages, facts = pr.plan_stages("paper", timing=False)
    assert facts["device"] == "cuda"
    gen = {s.name: s for s in stages}["generate many"]
    assert gen.frames == 32_768 * 10_000  # one 10K-step trajectory per env
    assert gen.disk_raw > 128 * 128 * 3 * gen.frames  # frames alone: 16 TB


def test_bench_copy_matches_the_json():
    d = json.loads((REPO / pr.BENCH_JSON).read_text())
    for key, value in pr.PLAN_BENCH.items():
        v = d
        for k in key.split("."):
            v = v[k]
        assert v == value, key


def _tiny_sets(out: Path) -> dict[str, Path]:
    """The tiny plan's data stage alone (as demo_maze writes it)."""
    from l2world.data.maze_topdown import generate_topdown
    p = dm.PLANS["tiny"]
    names, evals = dm.set_names(p)
    return {k: generate_topdown(n, out / "data" / k, view=p.view, window=p.window,
                                progress=False) for k, n in {**names, **evals}.items()}


@pytest.mark.slow
def test_tiny_plan_frames_and_disk_match_its_data(tmp_path):
    roots = _tiny_sets(tmp_path)
    stages = {s.name: s for s in pr.plan_stages("tiny", timing=False)[0]}
    for k, root in roots.items():
        m = json.loads((root / "manifest.json").read_text())
        st = stages[f"generate {k}"]
        assert st.frames == m["config"]["n_frames"]
        real = pr._tree_bytes(root)
        assert abs(st.disk_raw - real) <= 0.05 * real, (k, st.disk_raw, real)


def test_first_person_layout_matches_a_generated_set(tmp_path):
    from l2world.data.maze import generate_maze
    from l2world.data.maze_sets import custom_name
    name = custom_name(4, 40, 320, 7)
    root = generate_maze(name, tmp_path / "fp", resolution=32, progress=False)
    real = pr._tree_bytes(root)
    est = pr.store_bytes(pr.set_layout(name), pr.obs_bytes("first-person", 32, 8),
                         "first-person")
    assert abs(est - real) <= 0.05 * real, (est, real)


Usage = namedtuple("Usage", "total used free")


def test_disk_refusal_one_line_exit_2_nothing_written(tmp_path, monkeypatch, capsys):
    from l2world import cli
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**6, 10**6 - 1000, 1000))
    out = tmp_path / "demo"
    assert cli.main(["demo", "maze", "--plan", "tiny", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "generate many" in err[0] and "refused" in err[0], err
    assert not out.exists()


def test_disk_check_counts_what_is_already_there(tmp_path, monkeypatch):
    _tiny_sets(tmp_path)
    stages = pr.plan_stages("tiny", timing=False)[0]
    data = sum(s.disk_stored for s in stages if s.kind == "generate")
    rest = sum(s.disk_stored for s in stages) - data
    monkeypatch.setattr(shutil, "disk_usage",
                        lambda p: Usage(10**9, 0, rest + 0.06 * data))  # the data is on disk
    pr.check_disk(stages, tmp_path)
    with pytest.raises(pr.DiskError):
        pr.check_disk(stages, tmp_path / "elsewhere")


def test_dry_run_refuses_after_printing(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**6, 0, 1000))
    with pytest.raises(pr.DiskError, match="refused"):
        pr.dry_run(tmp_path / "demo", "tiny")
    assert "train many" in capsys.readouterr().out


@pytest.mark.slow
def test_tiny_plan_dry_run_against_the_real_run(tmp_path):
    """The whole tiny plan (~1-2.5 min here): dry-run disk against what it wrote."""
    stages, _ = pr.plan_stages("tiny")
    out = tmp_path / "demo"
    dm.demo_maze(out, "tiny", progress=False)
    by_path = {}
    for s in stages:
        by_path[s.path] = by_path.get(s.path, 0) + s.disk_stored
    for path, est in by_path.items():
        real = pr._tree_bytes(out / path)
        assert real > 0, path
        assert 0.3 * real <= est <= 3 * real, (path, est, real)
    total = sum(by_path.values())
    real = pr._tree_bytes(out)
    assert abs(total - real) <= 0.3 * real, (total, real)
