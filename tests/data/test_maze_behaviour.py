"""The behaviours of the top-down maze sets (data.maze_topdown: tour, goto) and the revisit
statistic in their manifests."""

import json

import numpy as np
import pytest

from l2world.data.format import DatasetError, ShardedDataset
from l2world.data.maze_sets import custom_name, make_task
from l2world.data.maze_topdown import generate_topdown, rollout
from l2world.data.revisits import revisit_stats
from l2world.data.verify import verify_dataset
from l2world.envs.maze.task import MazeSamplerConfig, free_cells
from l2world.envs.maze.textures import make_textures
from l2world.envs.maze.topdown import step_cell

TEX = make_textures(n=MazeSamplerConfig().n_textures, size=64)
NAME = custom_name(4, 150, 600, maze_size=9)


def _rollouts(behaviour: str, n: int = 16, steps: int = 600) -> list[dict]:
    return [rollout(make_task(0, NAME, e, 9), np.random.default_rng([7, e]), steps, 1, TEX, 5,
                    behaviour) for e in range(n)]


def test_goto_is_deterministic_and_walks_to_random_cells():
    task = make_task(0, NAME, 1, 9)
    a, b = (rollout(task, np.random.default_rng(3), 400, 1, TEX, 5, "goto") for _ in range(2))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    pose = a["pose"].astype(np.int64)
    new, _ = step_cell(task.grid_array(), pose[:-1], a["action"][:-1])
    np.testing.assert_array_equal(new, pose[1:])  # the same dynamics as the tour
    goals = {tuple(p) for p in pose[1:][a["reward"][:-1] == 1, :2]}
    free = set(free_cells(task.grid_array()))
    assert goals <= free and len(goals) > len(task.objects)  # points, not only the objects
    tour = rollout(task, np.random.default_rng(3), 400, 1, TEX, 5, "tour")
    assert not np.array_equal(tour["action"], a["action"])


@pytest.mark.slow
def test_goto_sees_more_of_a_small_maze_than_the_tour():
    """Measured (9 x 9, 16 trajectories x 600 steps, 4 seeds): goto reaches 92-96 % of the free
    cells against the tour's 82-86 %, and 35-37 % of its targets at t >= 101 are new views
    against 30-32 %; its old-revisit fraction is no higher (0.26-0.28 vs 0.28-0.30), because a
    tour retraces the same few routes between the objects (docs/maze-datasets.md, "Behaviour")."""
    out = {b: _rollouts(b) for b in ("tour", "goto")}
    cover = {b: np.mean([len(np.unique(o["pose"][:, :2], axis=0))
                         / len(free_cells(make_task(0, NAME, e, 9).grid_array()))
                         for e, o in enumerate(v)]) for b, v in out.items()}
    stats = {b: revisit_stats(np.stack([o["frames"] for o in v]),
                              np.stack([o["action"] for o in v]), t_min=100)
             for b, v in out.items()}
    assert cover["goto"] > cover["tour"] + 0.03
    assert stats["goto"]["new"] > stats["tour"]["new"] + 0.015


@pytest.mark.parametrize("view", ["topdown-raw", "topdown"])
def test_manifest_carries_the_revisit_stats(tmp_path, view):
    root = generate_topdown(NAME, tmp_path / "g", progress=False, view=view, window=5,
                            behaviour="goto", shard_frames=300)
    verify_dataset(root, progress=False)
    ds = ShardedDataset(root)
    m = ds.manifest
    assert m["config"]["behaviour"] == "goto" and len(m["shards"]) == 2
    key = "obs" if view == "topdown-raw" else "frames"
    obs = np.stack([ds.window(i, keys=[key])[key] for i in range(len(ds))])
    action = np.stack([ds.window(i, keys=["action"])["action"] for i in range(len(ds))])
    assert m["revisits"]["old_lag"] == 100
    for label, t_min in (("all", 0), ("t_ge_101", 100)):
        want = revisit_stats(obs, action, t_min)
        assert m["revisits"][label] == pytest.approx(want, abs=1e-6)
        assert sum(want.values()) == pytest.approx(1)
    assert m["revisits"]["t_ge_101"]["old"] > m["revisits"]["all"]["old"]  # memory grows
    with pytest.raises(DatasetError):  # the same directory with another behaviour is refused
        generate_topdown(NAME, tmp_path / "g", progress=False, view=view, window=5,
                         shard_frames=300)
    request = json.loads((root / "dataset.json").read_text())
    assert request.get("behaviour") == "goto"


def test_bad_behaviour_is_one_line_naming_the_valid_ones(tmp_path, capsys):
    from l2world.cli import main
    base = ["generate", "maze", "--envs", "4", "--traj-len", "60", "--frames", "240",
            "--maze-size", "9", "--no-progress"]
    assert main([*base, "--view", "topdown-raw", "--behaviour", "spiral",
                 "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "'spiral'" in err and "tour, goto" in err
    assert main([*base, "--behaviour", "goto", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "first-person" in err and "topdown" in err
    assert main([*base, "--view", "topdown-raw", "--behaviour", "goto",
                 "--out", str(tmp_path / "c")]) == 0
    assert ShardedDataset(tmp_path / "c").manifest["config"]["behaviour"] == "goto"
