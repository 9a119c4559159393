import math

import numpy as np
import pytest

from l2world.envs.maze import ACTIONS, Maze3DEnv, MazeSamplerConfig, sample_task
from l2world.envs.maze.oracle import (
    OracleAgent,
    behaviour_action,
    path_length,
    shortest_path,
)
from l2world.envs.maze.task import free_cells

STEP_CAP = 200  # steps per target before it counts as missed
REFERENCE_STEPS = 32  # Xenoverse's oracle, 15x15 mazes (shared/notes/reference-facts.md)


def blank(task, textures, poses, resolution):
    return np.zeros((len(poses), resolution, resolution, 3), dtype=np.uint8)


def open_grid(n, walls=()):
    grid = np.ones((n, n), dtype=np.int8)
    grid[1:-1, 1:-1] = 0
    for cell in walls:
        grid[cell] = 1
    return grid


@pytest.mark.slow
def test_oracle_reaches_targets_in_sampled_mazes():
    reached = missed = collisions = total_steps = 0
    for seed in range(10):
        task = sample_task(MazeSamplerConfig(), seed=seed)
        env = Maze3DEnv(task=task, resolution=32, render_fn=blank)
        _, info = env.reset(seed=seed)
        agent = OracleAgent(task, env.dynamics)
        k, done = 0, False
        while not done:
            _, _, done, _, new = env.step(agent.act(info["pose"], info["target_cell"]))
            k += 1
            total_steps += 1
            collisions += new["collided"]
            if new["target_index"] > info["target_index"]:
                reached, k = reached + 1, 0
            elif k >= STEP_CAP:
                missed += 1
                break
            info = new
    mean_steps = total_steps / max(reached, 1)
    print(f"oracle: {reached}/{reached + missed} targets, {mean_steps:.1f} steps per target "
          f"(reference ~{REFERENCE_STEPS}), {collisions} collisions in {total_steps} steps")
    assert reached >= 0.95 * (reached + missed)
    assert mean_steps < 1.5 * REFERENCE_STEPS
    assert collisions <= 0.01 * total_steps


def test_act_without_target_stops():
    task = sample_task(seed=0)
    assert OracleAgent(task).act(task.start, None) == 0


def test_path_never_enters_or_cuts_walls():
    rng = np.random.default_rng(0)
    for seed in range(5):
        grid = sample_task(seed=seed).grid_array()
        free = free_cells(grid)
        for _ in range(10):
            a, b = (free[i] for i in rng.choice(len(free), 2, replace=False))
            path = shortest_path(grid, a, b)
            assert path[0] == a and path[-1] == b
            for (r0, c0), (r1, c1) in zip(path, path[1:]):
                assert grid[r1, c1] == 0
                assert max(abs(r1 - r0), abs(c1 - c0)) == 1
                if r1 != r0 and c1 != c0:  # diagonal: both cells it passes between are free
                    assert grid[r1, c0] == 0 and grid[r0, c1] == 0


def test_path_length_optimal_on_hand_made_grids():
    grid = open_grid(7)
    path = shortest_path(grid, (1, 1), (5, 3))
    assert path_length(path) == pytest.approx(2 + 2 * math.sqrt(2))
    # A wall in the middle of a 3x3 room forbids every diagonal (each would cut its corner).
    path = shortest_path(open_grid(5, walls=[(2, 2)]), (1, 1), (3, 3))
    assert path_length(path) == pytest.approx(4.0) and len(path) == 5
    # A wall down column 3, open only at (5, 3): the gap is entered and left straight (the
    # diagonals into it would cut the wall's end), so 3 + sqrt 2 down, 2 through, 3 + sqrt 2 up.
    grid = open_grid(7, walls=[(1, 3), (2, 3), (3, 3), (4, 3)])
    path = shortest_path(grid, (1, 1), (1, 5))
    assert path_length(path) == pytest.approx(8 + 2 * math.sqrt(2))
    assert (5, 3) in path
    assert shortest_path(grid, (2, 2), (2, 2)) == [(2, 2)]


def test_behaviour_action():
    rng = np.random.default_rng(0)
    assert all(behaviour_action(7, 0.0, rng) == 7 for _ in range(200))
    draws = [behaviour_action(7, 1.0, rng) for _ in range(3400)]
    counts = np.bincount(draws, minlength=len(ACTIONS))
    assert (counts > 120).all()  # uniform over all 17: ~200 each
    changed = np.mean([behaviour_action(7, 0.3, rng) != 7 for _ in range(4000)])
    assert changed == pytest.approx(0.3 * 16 / 17, abs=0.03)
    a = [behaviour_action(3, 0.5, np.random.default_rng(5)) for _ in range(3)]
    b = [behaviour_action(3, 0.5, np.random.default_rng(5)) for _ in range(3)]
    assert a == b
    with pytest.raises(ValueError, match="noise"):
        behaviour_action(0, 1.5, rng)


def test_turn_in_place_shortcut_matches_step_pose():
    # act() skips integrating speed-0 actions; step_pose must agree (same pose, no impact).
    from l2world.envs.maze.dynamics import DynamicsConfig, step_pose

    task = sample_task(seed=3)
    grid, cfg = task.grid_array(), DynamicsConfig()
    for turn, speed in ACTIONS:
        if speed == 0.0:
            (x, y, h), impact = step_pose(grid, task.cell_size, task.start, turn, 0.0, cfg)
            want = (task.start[2] + turn * math.pi + math.pi) % (2 * math.pi) - math.pi
            assert (x, y, impact) == (task.start[0], task.start[1], 0.0)
            assert math.isclose(math.cos(h - want), 1.0, abs_tol=1e-9)
