"""MiniWorld envs (envs/miniworld): stable task ids, re-reset determinism, the room graph, and
the noise-free oracle reaching its goals. Skipped, with the reason, only where no headless GL
context can be made; a missing extra fails (make and CI install it)."""

import numpy as np
import pytest

from l2world.envs.errors import EnvError
from l2world.envs.miniworld import MiniWorldUnavailable, load_miniworld

try:
    load_miniworld()
except MiniWorldUnavailable as e:  # pragma: no cover - machines without EGL
    pytest.skip(str(e), allow_module_level=True)

from l2world.data.miniworld import rollout  # noqa: E402
from l2world.envs.miniworld.env import (VARIANTS, MiniWorldTask, open_task,  # noqa: E402
                                        place_agent, pose)
from l2world.envs.miniworld.oracle import RoomGraph  # noqa: E402


def test_task_ids_are_stable_and_bad_tasks_are_refused():
    t = MiniWorldTask("maze3x3", 5)
    assert t.task_id == "maze3x3-0000000005" and t.env_id == "MiniWorld-MazeS3-v0"
    with pytest.raises(EnvError, match="variant 'nope'; valid: maze2x2"):
        MiniWorldTask("nope", 1)
    with pytest.raises(EnvError, match="layout_seed"):
        MiniWorldTask("maze3x3", -1)


@pytest.mark.slow
def test_a_task_renders_the_same_whatever_was_reset_before():
    a = open_task(MiniWorldTask("fourrooms", 11), 32)[1].copy()
    open_task(MiniWorldTask("fourrooms", 12), 32)
    b = open_task(MiniWorldTask("fourrooms", 11), 32)[1]
    c = open_task(MiniWorldTask("fourrooms", 12), 32)[1]
    assert a.shape == (32, 32, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.slow  # ~6 s: three MiniWorld mazes rendered
def test_layout_seeds_change_maze_floor_plans():
    plans = {tuple(np.round(RoomGraph(open_task(MiniWorldTask("maze3x3", s), 32)[0])
                            .nodes.ravel(), 3)) for s in range(4)}
    assert len(plans) > 1


def test_room_graph_waypoints_lie_in_their_rooms_and_connect_every_room():
    env, _ = open_task(MiniWorldTask("maze3x3", 3), 32)
    g = RoomGraph(env)
    rooms = len(env.unwrapped.rooms)
    assert len(g.nodes) and len(g.nodes) % 2 == 0
    for m, p in enumerate(g.nodes):
        assert g.outside(p)[g.node_room[m]] < 0, m
        assert g.partner[g.partner[m]] == m and g.node_room[g.partner[m]] != g.node_room[m]
    dist, _ = g.distances_to(g.random_point(np.random.default_rng(0)))
    assert np.isfinite(dist).all() and set(g.node_room.tolist()) == set(range(rooms))


def test_place_agent_refuses_walls():
    env, _ = open_task(MiniWorldTask("oneroom", 1), 32)
    before = pose(env)
    assert place_agent(env, -50.0, -50.0, 0.0) is None
    assert np.array_equal(pose(env), before)


def _success(variants, seeds, n):
    reached = failed = 0
    for v in variants:
        mine = 0
        for s in seeds:
            d = rollout(MiniWorldTask(v, 2000 + s), np.random.default_rng(s), n, 32, noise=0.0)
            assert d["reward"].sum() == d["goals_reached"]
            mine, failed = mine + int(d["goals_reached"]), failed + int(d["goals_failed"])
        assert mine >= 1, v
        reached += mine
    return reached / (reached + failed)


@pytest.mark.slow
def test_the_noise_free_oracle_reaches_its_goals():
    # a goal is failed after 3x its planned path's forward steps + 60; measured: 98 % of 264
    # goals reached over every variant (the slow test); the misses are stalls at objects
    assert _success(["maze3x3", "fourrooms", "threerooms", "ymaze"], [0], 400) >= 0.9


@pytest.mark.slow
def test_the_noise_free_oracle_reaches_goals_in_every_variant():
    assert _success(sorted(VARIANTS), range(3), 600) >= 0.95


def test_noise_makes_the_oracle_worse():
    task, n = MiniWorldTask("maze3x3", 1000), 400
    clean = rollout(task, np.random.default_rng(0), n, 32, noise=0.0)
    noisy = rollout(task, np.random.default_rng(0), n, 32, noise=0.95)
    assert int(noisy["goals_reached"]) < int(clean["goals_reached"])


def test_a_missing_extra_is_one_line_naming_it(monkeypatch, tmp_path, capsys):
    import sys
    from l2world.cli import main
    from l2world.envs.miniworld import MiniWorldMissing
    monkeypatch.setitem(sys.modules, "pyglet", None)  # import pyglet -> ImportError
    with pytest.raises(MiniWorldMissing, match=r"pip install -e \.\[miniworld\]"):
        load_miniworld()
    assert main(["generate", "miniworld", "--envs", "1", "--traj-len", "4", "--frames", "4",
                 "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == ("l2world generate: error: the miniworld domain "
                                               "needs the extra: pip install -e .[miniworld]")
