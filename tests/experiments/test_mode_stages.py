"""``l2world theory mode`` on the stage runner (tiny models, one process): a second run skips
every stage, evaluations and the summary included; a deleted output redoes its stage and
what depends on it; a summary of other inputs is written again."""

import json

import pytest

from l2world.theory import mode, mode_report
from l2world.theory.mode import preset_config, run_mode
from test_fresh_outputs import age


@pytest.fixture
def study(tmp_path, monkeypatch):
    """run(cfg) -> the trainings, evaluations and summaries one run_mode did."""
    calls = []
    train, evaluate, write = mode.train_model, mode.evaluate_run, mode_report.write
    monkeypatch.setattr(mode, "train_model", lambda cfg, n, *a, **k: (
        calls.append(f"train {mode.run_name(n, cfg.train_seed)}"), train(cfg, n, *a, **k))[1])
    monkeypatch.setattr(mode, "evaluate_run", lambda m, s, c, r, name: (
        calls.append(f"evaluate {name}"), evaluate(m, s, c, r, name))[1])
    monkeypatch.setattr(mode_report, "write", lambda s, c, out: (
        calls.append("summary"), write(s, c, out))[1])
    for fig in ("plot", "plot_vs_envs"):  # the figures: tests/theory/test_mode.py (slow)
        monkeypatch.setattr(mode_report, fig, lambda *a: a[-1].write_text(""))

    def run(cfg=preset_config("tiny", env_counts=(2, 3), steps=3, workers=1, bootstrap=10),
            aged=True):
        calls.clear()
        s = run_mode(tmp_path, cfg, log=lambda m: None)
        if aged:
            age(tmp_path)  # what the next run writes is newer
        return list(calls), s
    return run, tmp_path


@pytest.mark.slow
def test_a_second_run_skips_every_stage(study):
    run, out = study
    calls, first = run()
    assert calls == ["train gsa-E2", "train gsa-E3", "evaluate gsa-E2", "evaluate gsa-E3",
                     "summary"]
    files = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    calls, again = run(aged=False)
    assert calls == [] and again == json.loads(json.dumps(first))
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == files


@pytest.mark.slow
def test_a_deleted_output_redoes_its_stage_and_what_depends_on_it(study):
    run, out = study
    _, first = run()
    (out / "curves/gsa-E3.json").unlink()
    calls, s = run()
    assert calls == ["evaluate gsa-E3", "summary"]
    # the same numbers from the kept evaluation and the redone one
    assert {n: d["diagnosis"] for n, d in s["models"].items()} == {
        n: d["diagnosis"] for n, d in first["models"].items()}
    (out / "runs/gsa-E2/model.pt").unlink()
    assert run()[0] == ["train gsa-E2", "evaluate gsa-E2", "summary"]
    (out / "mode.json").unlink()
    assert run()[0] == ["summary"]


@pytest.mark.slow
def test_a_summary_of_other_inputs_is_written_again(study):
    run, out = study
    run()
    calls, s = run(preset_config("tiny", env_counts=(2, 3), steps=3, workers=1, bootstrap=20))
    assert calls == ["summary"]  # bootstrap: an evaluation-only key, the models are kept
    calls, s = run(preset_config("tiny", env_counts=(3,), steps=3, workers=1, bootstrap=20))
    assert calls == ["summary"] and list(s["models"]) == ["gsa-E3"]
