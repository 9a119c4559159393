"""Reliability of the command line and the run directory (issue 20): a refused config leaves
nothing behind, a second process on a busy directory is refused, a bad checkpoint is one
line, flags of another family are refused, ``python -m l2world`` works."""

import fcntl
import os
import subprocess
import sys

import pytest

from helpers import tiny_config, tiny_dataset
from l2world import locks
from l2world.cli import main
from l2world.runs import RunError
from l2world.train.trainer import train


def test_refused_config_leaves_no_run_dir_and_the_fixed_one_trains(tmp_path):
    data, out = tiny_dataset(tmp_path), tmp_path / "run"
    with pytest.raises(RunError, match="seq_len"):
        train(tiny_config(seq_len=100_000), data, out, progress=False)
    assert not out.exists()
    train(tiny_config(), data, out, progress=False)  # not refused as "a different config"
    assert (out / "ckpt.pt").exists()


def test_a_second_trainer_on_a_busy_run_dir_is_refused(tmp_path, capsys):
    data, out = tiny_dataset(tmp_path), tmp_path / "run"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)  # another holder of the directory (a second open file)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        rc = main(["train", "--dataset", str(data), "--out", str(out), "--preset", "cartpole",
                   "tiny", "--no-progress"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and "another process" in err
        assert not any(out.iterdir())
    finally:
        os.close(fd)
    train(tiny_config(), data, out, progress=False)  # free again once the holder is gone
    with pytest.raises(locks.LockedError):  # and held while a train runs (from another fd)
        with locks.locked(out, "run"):
            fd2 = os.open(out, os.O_RDONLY)
            try:
                fcntl.flock(fd2, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise locks.LockedError("held") from None
            finally:
                os.close(fd2)


def test_a_file_that_is_not_a_checkpoint_is_one_line(tmp_path, capsys):
    data, run = tiny_dataset(tmp_path), tmp_path / "run"
    train(tiny_config(), data, run, progress=False)
    bad = tmp_path / "notes.pt"
    bad.write_text("hello, not a checkpoint\n")
    rc = main(["evaluate", "--run", str(run), "--checkpoint", str(bad), "--dataset", str(data),
               "--out", str(tmp_path / "res"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "not a readable l2world checkpoint" in err


@pytest.mark.parametrize("argv, flag", [
    (["cartpole", "--dataset", "1-env", "--view", "topdown"], "--view"),
    (["cartpole", "--dataset", "1-env", "--window", "5"], "--window"),
    (["cartpole", "--dataset", "1-env", "--part", "1/2"], "--part"),
    (["miniworld", "--envs", "2", "--maze-size", "9"], "--maze-size"),
    (["maze", "--dataset", "cpu-many-l", "--window", "5"], "--window")])
def test_flags_of_another_family_are_refused(argv, flag, tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["generate", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert flag in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.slow
def test_python_m_l2world_and_train_help_lists_the_models():
    from l2world.models.base import model_names
    r = subprocess.run([sys.executable, "-m", "l2world", "train", "--help"], capture_output=True,
                       text=True, check=True)
    flat = " ".join(r.stdout.split())
    assert all(name in flat for name in model_names())


def test_a_second_generate_into_a_busy_dir_is_refused(tmp_path, capsys):
    out = tmp_path / "d"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        assert main(["generate", "cartpole", "--dataset", "1-env", "--out", str(out),
                     "--scale", "0.001", "--no-progress"]) == 2
        assert "another process is writing this dataset" in capsys.readouterr().err
    finally:
        os.close(fd)
    assert main(["generate", "cartpole", "--dataset", "1-env", "--out", str(out),
                 "--scale", "0.001", "--no-progress"]) == 0


def test_gsa_backend_is_recorded_and_an_unusable_one_refused(tmp_path):
    import json
    data, out = tiny_dataset(tmp_path), tmp_path / "run"
    train(tiny_config(gsa_backend="ours"), data, out, progress=False)
    meta = json.loads((out / "config.json").read_text())
    assert meta["run"]["runtime"]["gsa_backend"] == "ours"
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows and all(r["gsa_backend"] == "ours" for r in rows)
    from l2world.models.ops.gsa import GSABackendError
    with pytest.raises(GSABackendError, match="needs a CUDA device"):  # fla on this CPU
        train(tiny_config(gsa_backend="fla"), data, tmp_path / "run-fla", progress=False)
    assert not (tmp_path / "run-fla").exists()


def test_a_checkpoint_from_before_a_new_model_option_still_loads(tmp_path):
    """A model option added later (here: the recall levers' lookup_init) with its default
    keeps old checkpoints loading; another value is still refused."""
    import torch
    from l2world.runs import load_run
    data, run = tiny_dataset(tmp_path), tmp_path / "run"
    train(tiny_config(), data, run, progress=False)
    ckpt = torch.load(run / "ckpt.pt", weights_only=False)
    del ckpt["model_config"]["lookup_init"]  # as saved before the option existed
    torch.save(ckpt, run / "old.pt")
    load_run(run, run / "old.pt")
    ckpt["model_config"]["n_slots"] += 1
    torch.save(ckpt, run / "other.pt")
    with pytest.raises(RunError, match="another model config"):
        load_run(run, run / "other.pt")


def test_a_run_from_before_a_new_model_option_resumes(tmp_path):
    import json
    data, run = tiny_dataset(tmp_path), tmp_path / "run"
    train(tiny_config(), data, run, progress=False)
    path = run / "config.json"
    meta = json.loads(path.read_text())
    del meta["run"]["model"]["lookup_init"]  # as written before the option existed
    path.write_text(json.dumps(meta))
    train(tiny_config(), data, run, progress=False)  # resumes, not refused
    with pytest.raises(RunError, match="different config"):
        train(tiny_config(n_slots=3), data, run, progress=False)


def test_the_parser_imports_neither_torch_nor_numba():
    """`l2world --help` (and building the parser for any command) stays fast: the modules that
    pull in torch or numba are imported by the commands that run, not by the parser."""
    code = ("import sys, l2world.cli; l2world.cli.parser(); "
            "print(sorted(m for m in ('torch', 'numba') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"
