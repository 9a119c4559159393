"""The compiled motion/oracle kernels equal the pure-Python references bit for bit."""

import numpy as np
import pytest

from l2world.envs.errors import EnvError
from l2world.envs.maze import ACTIONS, DynamicsConfig, MazeSamplerConfig, sample_task, step_pose
from l2world.envs.maze.dynamics import disc_hits_wall
from l2world.envs.maze.motion_kernels import disc_hits_wall_k, step_batch_k, step_pose_k
from l2world.envs.maze.oracle import BatchOracle, OracleAgent
from l2world.envs.maze.render import stack_task_arrays
from l2world.envs.maze.vector import MazeBatch


def _tasks():
    return [sample_task(seed=4), sample_task(MazeSamplerConfig(n=9, n_objects=(2, 3)), seed=5),
            sample_task(seed=6)]


def _free_poses(task, rng, k, radius):
    """k random poses anywhere in free space (many close to walls), not only cell centres."""
    grid, out = task.grid_array(), []
    while len(out) < k:
        x, y = rng.uniform(0, task.n * task.cell_size, 2)
        if not disc_hits_wall(grid, task.cell_size, x, y, radius):
            out.append((x, y, rng.uniform(-4, 4)))  # headings beyond [-pi, pi) on purpose
    return np.array(out)


def test_hit_test_and_step_match_reference():
    rng, cfg = np.random.default_rng(0), DynamicsConfig()
    for task in _tasks():
        grid, cs = task.grid_array(), task.cell_size
        for x, y, _ in rng.uniform(-0.5, task.n * cs + 0.5, (300, 3)):
            assert disc_hits_wall_k(grid, cs, x, y, cfg.radius) == disc_hits_wall(
                grid, cs, x, y, cfg.radius)
        for pose in _free_poses(task, rng, 150, cfg.radius):
            a = int(rng.integers(len(ACTIONS)))
            turn, speed = ACTIONS[a]
            ref, impact = step_pose(grid, cs, tuple(pose), turn, speed, cfg)
            got = step_pose_k(grid, cs, *pose, turn, speed, cfg.dt, cfg.substeps, cfg.radius)
            assert got == (*ref, impact), (pose, a)  # exact, not approximate


def test_batched_step_on_padded_grids_matches_reference():
    rng, cfg = np.random.default_rng(1), DynamicsConfig(substeps=7, radius=0.15)
    ts = _tasks()
    arrays = stack_task_arrays(ts)  # the 9x9 maze is padded to 15x15 with walls
    for _ in range(20):
        poses = np.stack([_free_poses(t, rng, 1, cfg.radius)[0] for t in ts])
        actions = rng.integers(len(ACTIONS), size=len(ts))
        expect = [step_pose(t.grid_array(), t.cell_size, tuple(p), *ACTIONS[a], cfg)
                  for t, p, a in zip(ts, poses, actions)]
        impact = np.zeros(len(ts))
        step_batch_k(arrays["grids"], arrays["cell_size"], poses,
                     np.array([ACTIONS[a][0] for a in actions]),
                     np.array([ACTIONS[a][1] for a in actions]), cfg.dt, cfg.substeps,
                     cfg.radius, impact)
        assert [(tuple(p), i) for p, i in zip(poses, impact)] == expect


def test_batch_oracle_matches_oracle_agent():
    rng = np.random.default_rng(2)
    ts = _tasks()
    batch = BatchOracle(ts, stack_task_arrays(ts)["grids"])
    refs = [OracleAgent(t) for t in ts]
    n_moving = 0
    for step in range(120):
        poses = np.stack([_free_poses(t, rng, 1, 0.2)[0] for t in ts])
        targets = [None if step % 7 == b else t.objects[int(rng.integers(len(t.objects)))][:2]
                   for b, t in enumerate(ts)]
        got = batch.act(poses, targets)
        expect = [o.act(p, c) for o, p, c in zip(refs, poses, targets)]
        assert got.tolist() == expect, step
        n_moving += sum(ACTIONS[a][1] > 0 for a in expect)
    assert n_moving > 50  # walking actions, not only turns, were compared


def test_batch_oracle_bad_target_raises_as_reference():
    task = sample_task(seed=4)
    grid = task.grid_array()
    wall = next((r, c) for r in range(1, task.n - 1) for c in range(1, task.n - 1) if grid[r, c])
    batch = BatchOracle([task], stack_task_arrays([task])["grids"])
    for act in (lambda: batch.act(np.array([task.start]), [wall]),
                lambda: OracleAgent(task).act(task.start, wall)):
        with pytest.raises(EnvError, match=rf"goal: cell \({wall[0]}, {wall[1]}\) is a wall"):
            act()


def test_maze_batch_step_matches_step_pose():
    ts = _tasks()
    batch = MazeBatch(ts, resolution=32)
    batch.reset(rng=np.random.default_rng(3))
    rng = np.random.default_rng(4)
    for _ in range(40):
        before = batch.poses.copy()
        actions = rng.integers(len(ACTIONS), size=len(ts))
        _, _, _, info = batch.step(actions)
        for b, t in enumerate(ts):
            ref, impact = step_pose(t.grid_array(), t.cell_size, tuple(before[b]),
                                    *ACTIONS[actions[b]], batch.dynamics)
            assert tuple(info["pose"][b]) == ref and info["impact_speed"][b] == impact
