"""`l2world demo maze` end to end at the tiny plan: every stage, the results and the page."""

import dataclasses
import json
import os
import re
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from l2world.cli import main
from l2world.demo_maze import PLANS, DemoError, _scaled, demo_maze
from l2world.eval.findings import VERDICTS


def test_scale_multiplies_frames_and_steps_and_is_checked():
    cpu = PLANS["cpu"]
    p = _scaled(cpu, 0.5)
    assert p.frames == cpu.many_envs * cpu.long_len  # never below one trajectory per env
    assert "max_steps=200" in p.model_set and p.vae_steps == cpu.vae_steps // 2
    assert _scaled(cpu, 2).frames == 2 * cpu.frames
    with pytest.raises(DemoError, match="scale"):
        _scaled(PLANS["cpu"], 0)
    with pytest.raises(DemoError, match="plan"):
        demo_maze("/nonexistent", plan="huge")


def test_plans_resolve_to_the_recorded_values():
    """The plans, written with keywords (MazeDemoPlan is kw_only), are field for field the ones
    of the positional code they replaced (tests/demo_maze_plans.json, recorded from 75c36fd)."""
    recorded = json.loads((Path(__file__).parent / "demo_maze_plans.json").read_text())
    now = json.loads(json.dumps({k: dataclasses.asdict(p) for k, p in PLANS.items()}))
    assert now == recorded
    with pytest.raises(TypeError):
        type(PLANS["cpu"])("topdown-raw")  # positional construction is refused


@pytest.mark.slow
def test_demo_maze_tiny_end_to_end(tmp_path, capsys):
    out = tmp_path / "dm"
    assert main(["demo", "maze", "--plan", "tiny", "--out", str(out), "--no-progress",
                 "--with-baselines"]) in (0, None)
    res = out / "results"
    files = sorted(p.name for p in res.glob("*.parquet"))
    # every model on the unseen set and on its own seen set
    for run, seen in (("many", "seen-many"), ("few", "seen-few"), ("short", "seen-many"),
                      ("many", "seen-few"), ("short", "seen-few")):
        assert any(f.startswith(f"{run}__eval-unseen") for f in files), files
        seen_name = json.loads((out / "data" / seen / "manifest.json").read_text())["name"]
        assert any(f.startswith(f"{run}__{seen_name}__") for f in files), files
    # the ablation: the same model without the plan's levers, on the unseen mazes only
    assert any(f.startswith("plain__eval-unseen") for f in files), files
    assert not any(f.startswith("plain__") and "unseen" not in f for f in files), files
    cfg = {k: json.loads((out / "runs" / k / "config.json").read_text())["run"]["model"]
           for k in ("many", "plain")}
    assert cfg["many"]["recall_head"] and not cfg["plain"]["recall_head"]
    for base in ("dreamer", "nwm"):
        assert any(f.startswith(f"{base}-many__eval-unseen") for f in files), files
    metrics = set(pq.read_table(next(res.glob("many__eval-unseen*.parquet")),
                                columns=["metric"]).to_pydict()["metric"])
    assert {"mse", "mse_copy_last"} <= metrics  # raw top-down cells: no VAE, copy-last scored
    assert {"mse@w1", "mse@w10"} <= metrics, metrics  # the horizon control
    assert not (out / "vae").exists()
    assert len(list(res.glob("diagnose-shuffle*.json"))) == 3
    maps = [json.loads(f.read_text()) for f in res.glob("diagnose-memory-map*.json")]
    assert sorted(m["run"] for m in maps) == ["few", "many"]
    assert all(m["dataset"].startswith("eval-homogeneous-") and len(set(m["env_id"])) == 4
               for m in maps)
    assert json.loads((res / "demo-maze.json").read_text())["runs"]["few"] == "few"
    batch = {k: json.loads((out / "runs" / k / "config.json").read_text())["run"]["optim"][
                 "batch_size"]
             for k in ("many", "few", "short")}
    assert batch == {"many": 4, "few": 4, "short": 16}  # the same frames per step (40 vs 10)
    shown = json.loads(next((res / "strips").glob("strips__*.json")).read_text())
    assert [r["name"] for r in shown["runs"]] == ["many", "few", "short"]
    md = (out / "report" / "report.md").read_text()
    assert "## The paper's maze findings at this budget" in md
    section = md.split("## The paper's maze findings at this budget")[1].split("\n\n")[2]
    verdict = {r.split(" | ")[1]: r.split("**")[-2] for r in section.splitlines()[2:]}
    assert len(verdict) == 12 and set(verdict.values()) <= set(VERDICTS), verdict
    assert any("without recall_head=true" in k for k in verdict), verdict
    gain = next(v for k, v in verdict.items() if "ideal learner with memory 10" in k)
    assert gain != "not measured"  # the top-down set's ideal learners beside the restarts
    old = next(v for k, v in verdict.items() if "recallable-old" in k)
    assert old == "not measured"  # 40 steps hold no match 100 steps back
    assert "mse_ideal_all" in metrics and "recall_lag" in metrics
    assert "gain of the full context" in md  # the horizon control next to the findings
    assert "Baselines in this report: dreamer, nwm. The paper's expectation" in md
    html = (out / "report" / "report.html").read_text()
    assert "paper&#x27;s expectation" in html or "paper's expectation" in html
    assert "<img" in html and re.search(r"shuffle", html, re.I)
    assert 'id="strips"' in html and "memory-map" in html
    # as a user reads it: the findings first, the headline figure next, the files folded
    assert re.findall(r"<h2[^>]*>(.*?)</h2>", html)[:2] == [
        "The paper's maze findings at this budget", "Prediction error vs context"]
    assert re.search(r"<details>\s*<summary>Built from \d+ result files", html)
    assert "| evaluation set | seen-few | the few set's mazes |" in md
    assert "| unseen | custom-" in md and "| dreamer-many |" in md  # sets by role, runs by name
    assert "done; report:" in capsys.readouterr().out
    # run again: every stage is complete, the report included; a newer results file redoes
    # the report alone
    built = (out / "report" / "report.html").stat().st_mtime_ns
    main(["demo", "maze", "--plan", "tiny", "--out", str(out), "--no-progress",
          "--with-baselines"])
    log = capsys.readouterr().out
    assert "report: done" not in log and ", report" in log, log
    assert (out / "report" / "report.html").stat().st_mtime_ns == built
    later = built + 10**9
    os.utime(next(res.glob("many__eval-unseen*.parquet")), ns=(later, later))
    main(["demo", "maze", "--plan", "tiny", "--out", str(out), "--no-progress",
          "--with-baselines"])
    log = capsys.readouterr().out
    assert "report: done" in log and "evaluate many on unseen: done" not in log, log


def test_baseline_note_only_where_a_baseline_is():
    from l2world.report.report import baseline_note
    assert baseline_note({"l2world-image", "l2world-raw"}) == []
    assert "fall behind it as T grows" in baseline_note({"nwm", "l2world-image"})[0]
