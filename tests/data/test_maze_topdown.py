"""The top-down maze view (envs.maze.topdown) and its datasets (data.maze_topdown)."""

import numpy as np
import pytest

from l2world.data.format import DatasetError, ShardedDataset
from l2world.data.maze_sets import custom_name, make_task
from l2world.data.maze_topdown import WINDOW, generate_topdown, rollout
from l2world.envs.errors import EnvError
from l2world.envs.maze.task import MazeSamplerConfig
from l2world.envs.maze.textures import make_textures
from l2world.envs.maze.topdown import (DIRS, FORWARD, LEFT, RIGHT, TopDownView, agent_col,
                                       distance_field4, next_action, step_cell)

NAME = custom_name(4, 60, 240, maze_size=9)
TEX = make_textures(n=MazeSamplerConfig().n_textures, size=64)


def _task(e=0):
    return make_task(0, NAME, e, 9)


def _reference_view(view: TopDownView, pose) -> np.ndarray:
    """The whole map drawn north-up, turned as a picture so that the heading points up, then
    the window cut out around the agent: an independent route to the same frame."""
    r, c, h = pose
    p, w, pad = view.cell_px, view.window, view.pad
    page = view.cells[3]  # heading 3 (-row) is already "up" on the page: patches unturned
    m = page.shape[0]
    img = page.transpose(0, 2, 1, 3, 4).reshape(m * p, m * p, 3)
    k = (h + 1) % 4  # quarter turns counter-clockwise that bring heading h to "up"
    rot = np.rot90(img, k=k, axes=(0, 1))
    cells = np.arange(m * m).reshape(m, m)
    rc = np.rot90(cells, k=k)
    rr, cc = np.argwhere(rc == (r + pad) * m + (c + pad))[0]  # the agent's cell after turning
    top, left = rr - (w - 1), cc - agent_col(w)
    return rot[top * p:(top + w) * p, left * p:(left + w) * p]


def test_render_matches_turning_the_whole_map():
    task = _task()
    view = TopDownView(task, TEX, window=WINDOW, cell_px=4)
    grid = task.grid_array()
    rng = np.random.default_rng(0)
    free = np.argwhere(grid == 0)
    poses = np.array([[*free[rng.integers(len(free))], h] for h in range(4) for _ in range(5)])
    frames = view.render(poses)
    assert frames.shape == (20, 32, 32, 3) and frames.dtype == np.uint8
    for f, pose in zip(frames, poses):
        np.testing.assert_array_equal(f, _reference_view(view, pose))


def test_turning_rotates_what_is_seen():
    """After a left turn, the cells the agent had on its left are ahead of it."""
    task = _task(1)
    view = TopDownView(task, TEX, window=7, cell_px=1)  # odd window: the agent is centred
    grid = task.grid_array()
    r, c = np.argwhere(grid == 0)[0]
    f0 = view.render([[r, c, 0]])[0]
    f1 = view.render([[r, c, 3]])[0]  # heading 3 = a left turn from heading 0
    a = agent_col(7)
    # row "ahead by j" in f1 equals column "left by j" in f0 (on the agent's row)
    for j in range(1, 4):
        np.testing.assert_array_equal(f1[6 - j, a], f0[6, a - j])


def test_step_cell_dynamics():
    grid = np.ones((5, 5), np.int8)
    grid[1:4, 2] = 0  # a vertical corridor in column 2
    pose = np.array([[2, 2, 1], [3, 2, 1], [2, 2, 0], [2, 2, 0]])
    new, hit = step_cell(grid, pose, np.array([FORWARD, FORWARD, LEFT, RIGHT]))
    np.testing.assert_array_equal(new, [[3, 2, 1], [3, 2, 1], [2, 2, 3], [2, 2, 1]])
    np.testing.assert_array_equal(hit, [False, True, False, False])
    with pytest.raises(EnvError, match="actions"):
        step_cell(grid, pose[:1], np.array([3]))


def test_noise_free_oracle_reaches_every_goal():
    task = _task(2)
    grid = task.grid_array()
    for goal in [tuple(o[:2]) for o in task.objects]:
        dist = distance_field4(grid, goal)
        for start in np.argwhere(np.isfinite(dist))[:10]:
            pose = np.array([*start, 0])
            for _ in range(int(dist[tuple(start)]) * 3 + 2):  # <= 2 turns per forward move
                if tuple(pose[:2]) == goal:
                    break
                pose = step_cell(grid, pose[None], np.array([next_action(dist, pose)]))[0][0]
            assert tuple(pose[:2]) == goal


def test_stored_trajectory_follows_dynamics_and_view():
    task = _task(3)
    rng = np.random.default_rng(5)
    out = rollout(task, rng, 80, 4, TEX)
    pose = out["pose"].astype(np.int64)
    new, hit = step_cell(task.grid_array(), pose[:-1], out["action"][:-1])
    np.testing.assert_array_equal(new, pose[1:])
    np.testing.assert_array_equal(hit, out["collided"][:-1])
    view = TopDownView(task, TEX, WINDOW, 4)
    np.testing.assert_array_equal(view.render(pose), out["frames"])
    assert 0 < out["reward"].sum()  # the tour reaches objects
    assert len(np.unique(pose[:, :2], axis=0)) > 5  # it moves


@pytest.mark.slow
def test_dataset_bytes_do_not_depend_on_shards_and_resume(tmp_path):
    a = generate_topdown(NAME, tmp_path / "a", progress=False)
    b = generate_topdown(NAME, tmp_path / "b", progress=False, shard_frames=60, workers=2)
    da, db = ShardedDataset(a), ShardedDataset(b)
    assert db.manifest["spec"]["n_actions"] == 3 and db.manifest["config"]["view"] == "topdown"
    for key in ("frames", "action", "pose"):
        np.testing.assert_array_equal(np.stack([da.window(i, keys=[key])[key] for i in range(4)]),
                                      np.stack([db.window(i, keys=[key])[key] for i in range(4)]))
    assert generate_topdown(NAME, tmp_path / "a", progress=False) == a  # complete: kept
    with pytest.raises(DatasetError):  # same directory, another request
        generate_topdown(NAME, tmp_path / "a", progress=False, seed=1)


def test_bad_resolution_is_refused(tmp_path):
    with pytest.raises(DatasetError, match="resolution 36"):
        generate_topdown(NAME, tmp_path / "x", resolution=36, progress=False)


def test_dirs_are_clockwise_on_the_page():
    # heading h + 1 is h turned right: on the page (row down), east -> south -> west -> north
    assert [tuple(d) for d in DIRS] == [(0, 1), (1, 0), (0, -1), (-1, 0)]
    assert RIGHT != LEFT


def test_raw_view_is_the_cell_colours_of_the_frames(tmp_path):
    raw = ShardedDataset(generate_topdown(NAME, tmp_path / "r", progress=False, view="topdown-raw"))
    img = ShardedDataset(generate_topdown(NAME, tmp_path / "i", progress=False, resolution=8))
    spec = raw.manifest["spec"]
    assert spec["obs_kind"] == "raw" and spec["obs_shape"] == [192] and spec["n_actions"] == 3
    obs = raw.window(1, keys=["obs"])["obs"]
    frames = img.window(1, keys=["frames"])["frames"]
    np.testing.assert_array_equal(obs, frames.reshape(len(frames), -1).astype(np.float32) / 255)
    with pytest.raises(DatasetError, match="view"):
        generate_topdown(NAME, tmp_path / "x", progress=False, view="side")


def test_window_option_sizes_the_view_and_is_part_of_the_request(tmp_path):
    raw = ShardedDataset(generate_topdown(NAME, tmp_path / "w5", progress=False,
                                          view="topdown-raw", window=5))
    spec = raw.manifest["spec"]
    assert spec["obs_shape"] == [75] and raw.manifest["config"]["window"] == 5
    assert spec["extra"]["references"] == ["copy_last"]  # the evaluator scores copy-last too
    obs = raw.window(2, keys=["obs"])["obs"]
    one = ShardedDataset(generate_topdown(NAME, tmp_path / "p5", progress=False, window=5,
                                          resolution=5))  # one pixel per cell
    frames = one.window(2, keys=["frames"])["frames"]
    np.testing.assert_array_equal(obs, frames.reshape(len(frames), -1).astype(np.float32) / 255)
    frames = ShardedDataset(generate_topdown(NAME, tmp_path / "f5", progress=False, window=5))
    assert frames.manifest["spec"]["obs_shape"] == [20, 20, 3]  # 4 px per cell by default
    f = frames.window(2, keys=["frames"])["frames"]
    np.testing.assert_array_equal(f[:, ::4, ::4], one.window(2, keys=["frames"])["frames"])
    with pytest.raises(DatasetError):  # the same directory with another window is refused
        generate_topdown(NAME, tmp_path / "w5", progress=False, view="topdown-raw", window=6)
    with pytest.raises(DatasetError, match="--window must lie"):
        generate_topdown(NAME, tmp_path / "x", progress=False, window=2)


def test_cli_window(tmp_path):
    from l2world.cli import main
    main(["generate", "maze", "--view", "topdown-raw", "--window", "3", "--envs", "4",
          "--traj-len", "60", "--frames", "240", "--maze-size", "9", "--out", str(tmp_path / "c"),
          "--no-progress"])
    assert ShardedDataset(tmp_path / "c").manifest["spec"]["obs_shape"] == [27]


@pytest.mark.slow
def test_homogeneous_eval_set_differs_only_in_topology(tmp_path):
    import json

    from l2world.data.maze_sets import eval_name, get_spec
    name = eval_name(NAME, "homogeneous")
    spec = get_spec(name)
    assert (spec.n_envs, spec.traj_per_env, spec.unseen) == (4, 3, True)
    ds = ShardedDataset(generate_topdown(name, tmp_path / "h", progress=False, view="topdown-raw",
                                         window=5))
    assert ds.manifest["config"]["n_trajectories"] == 12
    env = np.concatenate([ds.window(i, keys=["env_index"])["env_index"].reshape(-1)[:1]
                          for i in range(12)])
    assert sorted(np.bincount(env).tolist()) == [3, 3, 3, 3]
    tasks = json.loads((tmp_path / "h" / "tasks.json").read_text())["tasks"]
    keys = [k for k in tasks[0] if k not in ("index", "grid", "task_id", "wall_texture",
                                              "objects", "start", "seed")]
    for t in tasks[1:]:  # everything but the topology (and what follows it) is the same
        assert {k: t[k] for k in keys} == {k: tasks[0][k] for k in keys}
    assert len({json.dumps(t["grid"]) for t in tasks}) == 4
    assert ds.manifest["env_overlap_with_training_sets"]  # checked against the training sets
    with pytest.raises(DatasetError, match="custom sets"):
        eval_name("cpu-few-l", "homogeneous")
