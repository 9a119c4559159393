import json
import shutil

import numpy as np
import pytest

from l2world.data.format import DatasetError, ShardedDataset, shard_name
from l2world.data import maze_sets
from l2world.data.maze import generate_maze, get_spec, make_task
from l2world.envs.maze.task import MazeTask

# cpu-few-s at this scale: 4 trajectories x 100 steps, 2 shards
TINY = {"scale": 0.004, "progress": False, "shard_frames": 200}


@pytest.fixture
def few_custom_checked(monkeypatch):
    """Unseen sets checked against the first 32 custom envs, not 1024: the check's cost."""
    monkeypatch.setattr(maze_sets, "CUSTOM_ENVS_CHECKED", 32)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return generate_maze("cpu-few-s", tmp_path_factory.mktemp("m") / "d", **TINY)


def test_round_trip(tiny):
    ds = ShardedDataset(tiny, kind="maze")
    assert len(ds) == 4 and len(ds.manifest["shards"]) == 2
    expect = {"frames": ((100, 32, 32, 3), np.uint8), "action": ((100,), np.uint8),
              "reward": ((100,), np.float32), "pose": ((100, 3), np.float64),
              "target": ((100,), np.int16), "collided": ((100,), np.bool_),
              "env_index": ((), np.int32), "noise": ((), np.float32)}
    for i in range(4):
        w = ds.window(i)
        for key, (shape, dtype) in expect.items():
            assert w[key].shape == shape and w[key].dtype == dtype, key
        assert w["frames"].std() > 5 and len(np.unique(w["frames"][:, 16, 16], axis=0)) > 3
        assert 0.05 <= w["noise"] <= 0.95 and w["action"].max() < 17
        task = make_task(0, "cpu-few-s", int(w["env_index"]))
        assert str(w["task_id"]) == task.task_id
    assert ds.column("env_index").tolist() == [0, 1, 2, 3]
    tasks = json.loads((tiny / "tasks.json").read_text())["tasks"]
    assert [MazeTask.from_dict({k: v for k, v in t.items() if k != "index"}).task_id
            for t in tasks] == ds.column("task_id").tolist()
    assert ds.column("reward").sum() > 0  # the oracle reaches targets


def test_window_reads_a_slice(tiny):
    ds = ShardedDataset(tiny)
    w = ds.window(3, start=37, length=9, keys=["frames", "pose"])
    assert w["frames"].shape == (9, 32, 32, 3)
    shard, j = ds.locate(3)
    assert isinstance(shard.arrays["frames"], np.memmap)
    np.testing.assert_array_equal(w["pose"], shard.arrays["pose"][j, 37:46])


@pytest.mark.slow  # regenerates the set (a spawned pool / another shard size)
def test_same_bytes_any_workers_and_resume(tiny, tmp_path):
    other = generate_maze("cpu-few-s", tmp_path / "w2", workers=2, **TINY)
    a, b = ShardedDataset(tiny).manifest, ShardedDataset(other).manifest
    assert a["shards"] == b["shards"]  # sha256 of every file
    shutil.rmtree(other / shard_name(1))
    (other / "manifest.json").unlink()
    generate_maze("cpu-few-s", other, **TINY)
    assert ShardedDataset(other).manifest["shards"] == a["shards"]


def test_refuses_a_different_dataset(tiny):
    with pytest.raises(DatasetError, match="different dataset"):
        generate_maze("cpu-few-s", tiny, seed=1, **TINY)


def test_eval_sets():
    unseen = get_spec("cpu-eval-unseen")
    seen = get_spec("eval-seen-cpu-few-s")
    assert seen.env_source == "cpu-few-s" and unseen.unseen


def test_unseen_disjoint(tmp_path, few_custom_checked):
    root = generate_maze("cpu-eval-unseen", tmp_path / "u", scale=0.01, progress=False)
    ds = ShardedDataset(root)
    overlap = ds.manifest["env_overlap_with_training_sets"]
    assert set(overlap) == {"cpu-many-l", "cpu-many-s", "cpu-few-l", "cpu-few-s",
                            "custom-n15[:32]"}
    assert not any(overlap.values())
    train = {make_task(0, "cpu-few-s", e).task_id for e in range(4)}
    assert not train & set(ds.column("task_id").tolist())


def test_seen_eval_shares_training_tasks(tmp_path, few_custom_checked):
    root = generate_maze("eval-seen-cpu-few-s", tmp_path / "s", scale=0.02, progress=False)
    ds = ShardedDataset(root)
    assert ds.manifest["env_overlap_with_training_sets"]["cpu-few-s"] == 4


def test_unknown_name_lists_valid():
    with pytest.raises(DatasetError, match="valid: .*maze-32k-l.*cpu-few-s"):
        generate_maze("nope", "/nonexistent")
    with pytest.raises(DatasetError, match="--scale"):
        generate_maze("cpu-few-s", "/nonexistent", scale=0)


def _tasks(root) -> list[MazeTask]:
    rows = json.loads((root / "tasks.json").read_text())["tasks"]
    return [MazeTask.from_dict({k: v for k, v in t.items() if k != "index"}) for t in rows]


def test_stored_poses_follow_the_dynamics(tiny):
    from l2world.envs.maze.dynamics import ACTIONS, DynamicsConfig, step_pose
    ds, tasks, cfg = ShardedDataset(tiny), _tasks(tiny), DynamicsConfig()
    for i in range(len(ds)):
        w = ds.window(i, keys=["pose", "action", "env_index", "collided"])
        task = tasks[int(w["env_index"])]
        grid = task.grid_array()
        for t in range(len(w["action"]) - 1):
            turn, speed = ACTIONS[int(w["action"][t])]
            nxt, impact = step_pose(grid, task.cell_size, tuple(w["pose"][t]), turn, speed, cfg)
            assert nxt == tuple(w["pose"][t + 1]), (i, t)  # float64 poses: exact
            assert (impact > 0) == w["collided"][t]
        assert len(np.unique(w["action"])) > 3  # the oracle and the noise both act


def test_stored_frames_equal_a_fresh_render_of_their_pose(tiny):
    from l2world.envs.maze.render import render_frames
    from l2world.envs.maze.textures import make_textures
    ds, tasks, textures = ShardedDataset(tiny), _tasks(tiny), make_textures(96, 64)
    mode = ds.manifest["config"]["texture_filter"]
    assert mode == "mip"  # the default
    for i in range(len(ds)):
        w = ds.window(i, keys=["frames", "pose", "env_index"])
        fresh = render_frames(tasks[int(w["env_index"])], textures, w["pose"], 32, mode)
        np.testing.assert_array_equal(fresh, w["frames"])
    wrong = render_frames(tasks[(int(w["env_index"]) + 1) % 4], textures, w["pose"], 32)
    assert not np.array_equal(wrong, w["frames"])  # the check can tell mazes apart
    other = render_frames(tasks[int(w["env_index"])], textures, w["pose"], 32, "nearest")
    assert not np.array_equal(other, w["frames"])  # ... and texture filters


@pytest.mark.slow  # regenerates the set (a spawned pool / another shard size)
def test_same_trajectories_whatever_the_shard_size(tiny, tmp_path):
    other = ShardedDataset(generate_maze("cpu-few-s", tmp_path / "s", **{**TINY,
                                                                       "shard_frames": 100}))
    ds = ShardedDataset(tiny)
    assert len(other.shards) == 4 != len(ds.shards)
    for key in ds.keys:
        np.testing.assert_array_equal(ds.column(key), other.column(key), err_msg=key)


def test_manifest_holds_the_spec(tiny):
    from l2world.data.spec import maze_spec, spec_of
    m = ShardedDataset(tiny).manifest
    assert spec_of(m) == maze_spec(32) and m["spec"] == json.loads(json.dumps(
        maze_spec(32).to_dict()))
