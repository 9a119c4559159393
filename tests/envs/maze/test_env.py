import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from l2world.envs.maze import (
    ACTIONS,
    MAZE_ENV_ID,
    Maze3DEnv,
    register_maze_envs,
    render_topdown,
    sample_task,
)
from l2world.envs.maze.dynamics import DynamicsConfig, disc_hits_wall


def blank(task, textures, poses, resolution):
    return np.zeros((len(poses), resolution, resolution, 3), dtype=np.uint8)


def free_neighbour(grid, cell):
    """A 4-neighbour of `cell` that is free, and the unit step (dr, dc) from it to `cell`."""
    r, c = cell
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        if grid[r + dr, c + dc] == 0:
            return (r + dr, c + dc), (-dr, -dc)
    raise AssertionError("no free neighbour")


def edge_pose(task, cell, direction, gap):
    """Pose in `cell`, `gap` metres from its edge towards `direction`, facing it."""
    dr, dc = direction
    x, y = task.cell_centre(*cell)
    half = task.cell_size / 2 - gap
    return (x + dc * half, y + dr * half, math.atan2(dr, dc))


def test_check_env_with_topdown_render():
    check_env(Maze3DEnv(resolution=32, render_fn=render_topdown), skip_render_check=True)


def test_check_env_with_the_first_person_renderer():
    from l2world.envs.maze.render import render_frames

    register_maze_envs()
    env = gym.make(MAZE_ENV_ID, resolution=32, render_mode="rgb_array").unwrapped
    assert env.render_fn is render_frames
    check_env(env)  # with the render check, through the registered id (its spec)
    obs, _ = env.reset(seed=3)
    task, poses = env.task, np.array([env.pose])
    np.testing.assert_array_equal(obs, render_frames(task, env.textures, poses, 32)[0])
    assert not np.array_equal(obs, render_topdown(task, env.textures, poses, 32)[0])


def test_missing_renderer_fails_loudly(monkeypatch):
    """No silent top-down fallback when numba's renderer cannot be imported."""
    import sys

    monkeypatch.setitem(sys.modules, "l2world.envs.maze.render", None)
    with pytest.raises(ImportError, match="first-person renderer.*render_fn=render_topdown"):
        Maze3DEnv(resolution=32)
    env = Maze3DEnv(resolution=32, render_fn=render_topdown)  # asked for explicitly
    assert env.reset(seed=0)[0].shape == (32, 32, 3)


def test_fallback_render_is_not_constant():
    env = Maze3DEnv(resolution=64, render_fn=render_topdown)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8
    assert len(np.unique(obs.reshape(-1, 3), axis=0)) >= 3
    turned, *_ = env.step(10)
    assert not np.array_equal(obs, turned)


def test_reset_reproducible():
    env = Maze3DEnv(resolution=32, render_fn=render_topdown)
    a, ia = env.reset(seed=4)
    b, ib = env.reset(seed=4)
    assert np.array_equal(a, b) and ia["task_id"] == ib["task_id"] and env.tour
    _, ic = env.reset(seed=5)
    assert ic["task_id"] != ia["task_id"]
    task = sample_task(seed=11)
    fixed = Maze3DEnv(task=task.to_dict(), resolution=32, render_fn=blank)
    _, info = fixed.reset(seed=0)
    assert info["task_id"] == task.task_id
    assert tuple(info["pose"]) == task.start


def test_seventeen_unique_actions_and_bad_actions():
    assert len(ACTIONS) == 17 and len(set(ACTIONS)) == 17
    env = Maze3DEnv(resolution=32, render_fn=blank)
    assert env.action_space == gym.spaces.Discrete(17)
    env.reset(seed=0)
    for bad in (-1, 17, 2.5, "a", True):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    with pytest.raises(ValueError, match="resolution"):
        Maze3DEnv(resolution=16)


def test_agent_never_enters_a_wall():
    env = Maze3DEnv(resolution=32, render_fn=blank)
    env.reset(seed=2)
    grid, task = env.task.grid_array(), env.task
    rng = np.random.default_rng(0)
    collisions = 0
    for a in rng.integers(0, 17, size=2000):
        _, _, terminated, _, info = env.step(int(a))
        r, c = info["cell"]
        assert grid[r, c] == 0
        assert not disc_hits_wall(grid, task.cell_size, *info["pose"][:2], env.dynamics.radius)
        collisions += info["collided"]
        if terminated:
            env.reset()
    assert collisions > 0  # the walls were actually tested


def test_collision_penalty_scales_with_speed():
    task = sample_task(seed=0)
    grid = task.grid_array()
    cell = next((r, c) for r, c in np.argwhere(grid == 0) if grid[r, c + 1] == 1)
    pose = edge_pose(task, tuple(cell), (0, 1), gap=0.5)  # 0.3 m from contact, facing +x
    env = Maze3DEnv(task=task, resolution=32, render_fn=blank, collision_penalty=0.1)
    rewards = {}
    for action in (11, 12):  # 0.5 m/s and 1.0 m/s straight ahead
        env.reset(seed=0, options={"pose": pose})
        _, rewards[action], _, _, info = env.step(action)
        assert info["collided"] and info["impact_speed"] == pytest.approx(ACTIONS[action][1])
        assert info["pose"][0] < pose[0] + 0.3 + 1e-9
    assert rewards[11] == pytest.approx(-0.05) and rewards[12] == pytest.approx(-0.1)
    env.reset(seed=0, options={"pose": pose})
    assert env.step(0)[1] == 0.0  # standing still costs nothing


def test_reward_on_reaching_the_target_and_info():
    task = sample_task(seed=1)
    env = Maze3DEnv(task=task, resolution=32, render_fn=blank)
    _, info = env.reset(seed=3)
    assert set(info) >= {"pose", "cell", "target_index", "target", "target_colour", "collided",
                         "task_id"}  # fmt: skip
    target = task.objects[info["target"]]
    assert info["target_cell"] == target[:2] and info["target_colour"] == target[2:]
    nb, direction = free_neighbour(task.grid_array(), target[:2])
    pose = edge_pose(task, nb, direction, gap=0.3)  # 0.3 m short of the target cell
    _, info = env.reset(seed=3, options={"pose": pose})
    _, reward, terminated, truncated, info = env.step(12)
    assert info["cell"] == target[:2]
    assert reward == 1.0 and not terminated and not truncated
    assert info["target_index"] == 1 and info["target_cell"] != target[:2]


def test_tour_terminates():
    task = sample_task(seed=1)
    env = Maze3DEnv(task=task, resolution=32, render_fn=blank)
    env.reset(seed=0)
    total, terminated = 0.0, False
    while not terminated:  # teleport next to each target in turn
        cell = task.objects[env.current_target()][:2]
        nb, direction = free_neighbour(task.grid_array(), cell)
        env.pose = edge_pose(task, nb, direction, gap=0.3)
        _, reward, terminated, _, info = env.step(12)
        total += reward
    assert total == pytest.approx(len(task.objects)) and info["target"] == -1


def test_registration_is_idempotent():
    register_maze_envs()
    register_maze_envs()
    env = gym.make(MAZE_ENV_ID, resolution=32, render_fn=blank)
    assert env.spec.max_episode_steps == 10000
    obs, _ = env.reset(seed=0)
    assert obs.shape == (32, 32, 3)
    env.close()


def test_dynamics_config_rejects_bad_values():
    with pytest.raises(ValueError):
        DynamicsConfig(substeps=0)
