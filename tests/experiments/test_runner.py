"""The stage runner: skips what is complete, resumes a killed run, keeps dependency order, and
names a failed stage in one line."""

import json
import os
import time
from pathlib import Path

import pytest
import torch

from l2world.errors import L2WorldError
from l2world.experiments import outputs
from l2world.experiments.runner import Stage, StageError, StepBar, last_step, run_stages


def write(path, text="x"):
    """A stage: writes ``path`` and logs its call beside it (calls.txt)."""
    path = Path(path)
    with open(path.parent / "calls.txt", "a") as f:
        f.write(path.name + "\n")
    path.write_text(text)
    return path.name


def flaky(path):
    """A stage killed the first time (raises), complete the second."""
    path = Path(path)
    if not (path.parent / "tried").exists():
        (path.parent / "tried").write_text("")
        raise RuntimeError("killed")
    return write(path)


def timed(path, seconds=0.0):
    """A stage that records when it started and ended."""
    t0 = time.time()
    time.sleep(seconds)
    Path(path).write_text(json.dumps([t0, time.time()]))


def fails(message):
    raise L2WorldError(message)


def calls(tmp_path):
    f = tmp_path / "calls.txt"
    return f.read_text().splitlines() if f.exists() else []


def chain(tmp_path, middle=write):
    """a -> b -> c, each with its file as its output."""
    return [Stage(n, fn, (tmp_path / n,), inputs=ins, outputs=(outputs.file(tmp_path / n),))
            for n, fn, ins in (("a", write, ()), ("b", middle, ("a",)), ("c", write, ("b",)))]


def test_a_stage_whose_outputs_are_complete_is_skipped(tmp_path):
    lines = []
    assert run_stages(chain(tmp_path), log=lines.append) == {"a": "a", "b": "b", "c": "c"}
    assert calls(tmp_path) == ["a", "b", "c"]
    assert run_stages(chain(tmp_path), log=lines.append) == {}
    assert calls(tmp_path) == ["a", "b", "c"]  # none ran again
    assert lines[-1] == "complete, kept: a, b, c"
    (tmp_path / "b").unlink()  # an output gone: that stage alone runs again
    assert run_stages(chain(tmp_path), log=lines.append) == {"b": "b"}


def test_a_killed_run_resumes_where_it_stopped(tmp_path):
    lines = []
    with pytest.raises(RuntimeError, match="killed"):  # a bug keeps its own exception
        run_stages(chain(tmp_path, flaky), log=lines.append)
    assert calls(tmp_path) == ["a"] and not (tmp_path / "c").exists()
    assert lines[-1] == "stage 'b' failed: RuntimeError: killed"
    assert run_stages(chain(tmp_path, flaky), log=lines.append) == {"b": "b", "c": "c"}
    assert calls(tmp_path) == ["a", "b", "c"]  # a was not redone


@pytest.mark.slow
def test_inputs_finish_before_their_stage_starts_in_the_pool(tmp_path):
    stages = [Stage("slow", timed, (tmp_path / "slow", 1.0)),
              Stage("after", timed, (tmp_path / "after",), inputs=("slow",)),
              Stage("free", timed, (tmp_path / "free",))]
    assert set(run_stages(stages, jobs=2, log=lambda m: None, poll_s=0.1)) == {
        "slow", "after", "free"}
    t = {n: json.loads((tmp_path / n).read_text()) for n in ("slow", "after", "free")}
    assert t["after"][0] >= t["slow"][1]
    assert t["free"][0] < t["slow"][1]  # independent: it did not wait for slow


@pytest.mark.slow
@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failed_stage_is_one_line_with_its_name(tmp_path, jobs):
    lines = []
    stages = [Stage("fine", write, (tmp_path / "fine",)),
              Stage("evaluate many on unseen", fails, ("no checkpoint\nsecond line",)),
              Stage("later", write, (tmp_path / "later",), inputs=("evaluate many on unseen",))]
    with pytest.raises(StageError) as e:
        run_stages(stages, jobs=jobs, log=lines.append, poll_s=0.1)
    assert str(e.value) == "stage 'evaluate many on unseen' failed: no checkpoint"
    assert str(e.value) in lines and not (tmp_path / "later").exists()


def test_bad_stage_lists_are_refused(tmp_path):
    with pytest.raises(StageError, match="two stages named 'a'"):
        run_stages([Stage("a", write, (tmp_path / "a",))] * 2)
    with pytest.raises(StageError, match=r"stage 'b': inputs \['c'\] are not declared before"):
        run_stages([Stage("b", write, (tmp_path / "b",), inputs=("c",)),
                    Stage("c", write, (tmp_path / "c",))])
    assert calls(tmp_path) == []


def test_results_are_complete_at_the_runs_checkpoint_step(tmp_path):
    """An evaluation is complete when its .json is there for the run's current checkpoint
    and the dataset's name; a training when its checkpoint is at its total steps."""
    from l2world.eval.evaluate import results_path
    from l2world.run_config import OptimConfig
    run, data, res = tmp_path / "runs" / "many", tmp_path / "set", tmp_path / "results"
    run.mkdir(parents=True), data.mkdir(), res.mkdir()
    (data / "manifest.json").write_text(json.dumps({"name": "eval-x",
                                                    "shards": [{"n_trajectories": 8}]}))
    done = outputs.evaluated(res, run, data)
    trained = outputs.trained(run, OptimConfig(max_steps=4), data)
    assert not done.complete() and not trained.complete()  # no checkpoint yet
    torch.save({"step": 3}, run / "ckpt.pt")
    assert not trained.complete()
    results_path(res, "many", "eval-x", 3, 0).with_suffix(".json").write_text("{}")
    assert done.complete()
    torch.save({"step": 4}, run / "ckpt.pt")
    assert trained.complete() and not done.complete()  # a newer checkpoint: evaluate again
    assert outputs.trained(run, OptimConfig(epochs=1.0, batch_size=2), data).complete()  # 4
    assert outputs.dataset(data).complete() and not outputs.dataset(tmp_path).complete()


def test_side_by_side_trainings_get_one_bar_over_their_logged_steps(tmp_path):
    runs = [tmp_path / "a", tmp_path / "b"]
    bar = StepBar(enabled=True)
    for r in runs:
        r.mkdir()
        bar.watch(r, 10)
    assert last_step(runs[0]) == 0  # no metrics yet
    (runs[0] / "metrics.jsonl").write_text(json.dumps({"step": 4}) + "\n")
    (runs[1] / "metrics.jsonl").write_text(json.dumps({"step": 25}) + "\n" + '{"st')  # torn
    bar.poll()
    assert bar.bar.total == 20 and bar.bar.n == 4  # a torn last line counts as 0
    (runs[1] / "metrics.jsonl").write_text(json.dumps({"step": 25}) + "\n")
    bar.poll()
    assert bar.bar.n == 14  # capped at each run's max steps
    bar.close()


def test_a_report_is_redone_only_when_a_source_file_is_newer(tmp_path):
    res, page = tmp_path / "results", tmp_path / "report" / "page.html"
    (res / "sub").mkdir(parents=True)
    page.parent.mkdir()
    (res / "sub" / "a.json").write_text("{}")

    def stages():
        return [Stage("report", write, (page,), outputs=(outputs.report(page, [res]),))]

    run_stages(stages())
    run_stages(stages())  # nothing newer than the page: kept
    assert (tmp_path / "report" / "calls.txt").read_text().split() == ["page.html"]
    later = page.stat().st_mtime_ns + 10**9  # a redone evaluation, deep in the folder
    os.utime(res / "sub" / "a.json", ns=(later, later))
    run_stages(stages())
    assert (tmp_path / "report" / "calls.txt").read_text().split() == ["page.html"] * 2
