"""Maze sets of one's own design: maze size, environments independent of the frame count,
their seen and unseen evaluation sets, and the overlap check that guards 'unseen'."""

import argparse
import json

import numpy as np
import pytest

from l2world.cli import main
from l2world.data import maze_sets
from l2world.data.format import DatasetError, ShardedDataset
from l2world.data.maze import generate_maze, maze_name_from_args
from l2world.data.maze_sets import custom_name, eval_name, get_spec, make_task

QUIET = {"progress": False}


@pytest.fixture(autouse=True)
def few_custom_checked(monkeypatch):
    monkeypatch.setattr(maze_sets, "CUSTOM_ENVS_CHECKED", 16)


def _ids(root) -> list[str]:
    return ShardedDataset(root).column("task_id").tolist()


def test_maze_size_is_in_the_name_the_request_and_the_mazes(tmp_path):
    name = custom_name(3, 20, 60, maze_size=9)
    assert name == "custom-e3-n9-l20-f60"
    root = generate_maze(name, tmp_path / "c", **QUIET)
    assert json.loads((root / "dataset.json").read_text())["maze_size"] == 9
    m = ShardedDataset(root).manifest
    assert m["config"]["maze_size"] == 9 and m["config"]["n_trajectories"] == 3
    tasks = json.loads((root / "tasks.json").read_text())["tasks"]
    assert all(np.array(t["grid"]).shape == (9, 9) for t in tasks)


def test_custom_envs_do_not_depend_on_frames_or_length_and_nest():
    a, b = get_spec("custom-e4-n9-l20-f80"), get_spec("custom-e4-n9-l50-f4000")
    assert a.env_source == b.env_source == "custom-n9"
    assert [make_task(0, a.env_source, e, 9).task_id for e in range(4)] == [
        make_task(0, b.env_source, e, 9).task_id for e in range(4)]
    assert get_spec("custom-e2-n9-l20-f40").env_source == a.env_source  # the first 2 of 4
    assert get_spec("custom-e4-n11-l20-f80").env_source != a.env_source
    assert make_task(1, a.env_source, 0, 9).task_id != make_task(0, a.env_source, 0, 9).task_id


def test_eval_seen_of_a_custom_set_holds_its_envs(tmp_path):
    train = generate_maze("custom-e3-n9-l20-f60", tmp_path / "t", **QUIET)
    name = eval_name("custom-e3-n9-l20-f60", "seen")
    assert name == "eval-seen-custom-e3-n9-l20"
    seen = generate_maze(name, tmp_path / "s", scale=0.25, **QUIET)
    assert set(_ids(seen)) == set(_ids(train))
    assert ShardedDataset(seen).manifest["env_overlap_with_training_sets"] == {
        "custom-n9[:16]": 3}


def test_eval_unseen_of_a_custom_set_is_checked_against_it(tmp_path):
    name = eval_name("custom-e20-n9-l20-f400", "unseen")
    assert name == "eval-unseen-custom-e20-n9-l20"
    root = generate_maze(name, tmp_path / "u", scale=0.25, **QUIET)
    m = ShardedDataset(root).manifest
    assert m["env_overlap_with_training_sets"] == {"custom-n9[:20]": 0}  # max(16, E = 20)
    train = {make_task(0, "custom-n9", e, 9).task_id for e in range(20)}
    assert not train & set(_ids(root))


def test_an_overlapping_unseen_set_is_refused(tmp_path, monkeypatch):
    spec = get_spec("eval-unseen-custom-e4-n9-l20")
    leaked = make_task(0, spec.env_source, 2, 9).task_id
    real = maze_sets.task_ids

    def with_leak(seed, source, n_envs, maze_size=15):
        ids = real(seed, source, n_envs, maze_size)
        return ids | {leaked} if source == "custom-n9" else ids
    monkeypatch.setattr(maze_sets, "task_ids", with_leak)
    with pytest.raises(DatasetError, match="overlap a training set.*custom-n9"):
        generate_maze(spec.name, tmp_path / "u", **QUIET)


def test_preset_unseen_sets_are_checked_against_custom_sets():
    spec = get_spec("cpu-eval-unseen")
    out = maze_sets.overlap_with_training_sets(spec, 0, [make_task(0, "custom-n15", 5).task_id])
    assert out["custom-n15[:16]"] == 1 and out["cpu-few-s"] == 0


def _args(**kw):
    base = dict(dataset=None, envs=None, traj_len=None, frames=None, maze_size=None,
                eval_seen_of=None, eval_unseen_of=None)
    return argparse.Namespace(**{**base, **kw})


def test_cli_names():
    assert maze_name_from_args(_args(envs=5, traj_len=30, frames=300)) == "custom-e5-n15-l30-f300"
    assert maze_name_from_args(_args(envs=5, traj_len=30, frames=300, maze_size=7)) == (
        "custom-e5-n7-l30-f300")
    assert maze_name_from_args(_args(eval_seen_of="custom-e5-n7-l30-f300")) == (
        "eval-seen-custom-e5-n7-l30")
    assert maze_name_from_args(_args(eval_seen_of="cpu-few-s")) == "eval-seen-cpu-few-s"
    assert maze_name_from_args(_args(eval_unseen_of="cpu-few-s")) == "cpu-eval-unseen"
    assert maze_name_from_args(_args(eval_unseen_of="maze-32k-l")) == "eval-unseen"
    for bad, match in [(_args(envs=5, traj_len=30), "all of"),
                       (_args(dataset="cpu-few-s", maze_size=9), "exactly one"),
                       (_args(envs=5, traj_len=30, frames=300, maze_size=8), "odd"),
                       (_args(eval_seen_of="cpu-eval-unseen"), "not a training set"),
                       (_args(dataset="custom-e5-l30-f300"), "unknown maze dataset")]:
        with pytest.raises(DatasetError, match=match):
            get_spec(maze_name_from_args(bad))


def test_cli_refuses_a_bad_maze_size_in_one_line(tmp_path, capsys):
    code = main(["generate", "maze", "--envs", "3", "--traj-len", "20", "--frames", "60",
                 "--maze-size", "4", "--out", str(tmp_path / "x"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "--maze-size" in err and len(err.splitlines()) == 1
