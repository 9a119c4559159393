"""Outputs that depend on their inputs (``outputs.newer``: a stage redone upstream redoes
this one; ``outputs.stamped``: the inputs a stage recorded) and ``stop_workers``: a failure
stops the running worker processes instead of waiting for them."""

import os
import time
from pathlib import Path

import pytest

from l2world.experiments import outputs
from l2world.experiments.runner import Stage, run_stages


def write(path):
    path = Path(path)
    with open(path.parent / "calls.txt", "a") as f:
        f.write(path.name + "\n")
    path.write_text("x")


def sleep_then_write(path, seconds):
    time.sleep(seconds)
    write(path)


def fail_soon():
    time.sleep(0.5)
    raise RuntimeError("broken")


def age(root, seconds=100):
    """Move every file's mtime back (order kept), so a file written next is newer."""
    for p in Path(root).rglob("*"):
        st = p.stat()
        os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns - int(seconds * 1e9)))


def calls(tmp_path):
    f = tmp_path / "calls.txt"
    return f.read_text().splitlines() if f.exists() else []


def chain(tmp_path):
    """a -> b -> c, each output newer than its input's."""
    stages, prev = [], None
    for n in "abc":
        out = outputs.file(tmp_path / n)
        if prev:
            out = outputs.newer(out, tmp_path / n, [tmp_path / prev])
        stages.append(Stage(n, write, (tmp_path / n,), inputs=(prev,) if prev else (),
                            outputs=(out,)))
        prev = n
    return stages


def test_a_redone_stage_redoes_what_depends_on_it_and_nothing_else(tmp_path):
    run_stages(chain(tmp_path), log=lambda m: None)
    age(tmp_path)
    assert run_stages(chain(tmp_path), log=lambda m: None) == {}
    (tmp_path / "b").unlink()
    assert set(run_stages(chain(tmp_path), log=lambda m: None)) == {"b", "c"}
    assert calls(tmp_path) == ["a", "b", "c", "b", "c"]


def test_stamped_outputs_are_complete_for_the_recorded_inputs_only(tmp_path):
    path = tmp_path / "summary.json"
    path.write_text("{}")
    assert not outputs.stamped(path, {"runs": ["a"]}).complete()  # no stamp: not complete
    outputs.write_stamp(path, {"runs": ("a",)})
    assert outputs.stamped(path, {"runs": ["a"]}).complete()
    assert not outputs.stamped(path, {"runs": ["a", "b"]}).complete()
    outputs.stamp_path(path).write_text("{torn")
    assert not outputs.stamped(path, {"runs": ["a"]}).complete()


@pytest.mark.slow
def test_stop_workers_ends_the_running_stages_on_a_failure(tmp_path):
    """The runner's default lets a running stage finish after another failed; stop_workers
    terminates its worker (theory mode: a training checkpoints and stops), so the failure
    comes at once and the stage never writes its output."""
    stages = [Stage("long", sleep_then_write, (tmp_path / "long", 120.0)),
              Stage("bad", fail_soon)]
    t0 = time.time()
    with pytest.raises(RuntimeError, match="broken"):
        run_stages(stages, jobs=2, log=lambda m: None, poll_s=0.1, stop_workers=True)
    assert time.time() - t0 < 60  # the stage sleeps 120 s (spawns are slow on a busy machine)
    time.sleep(0.5)
    assert not (tmp_path / "long").exists()
