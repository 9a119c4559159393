import numpy as np
import pytest

from l2world.envs.maze import ACTIONS, Maze3DEnv, MazeSamplerConfig, sample_task
from l2world.envs.maze.oracle import OracleAgent
from l2world.envs.maze.vector import MazeBatch

RES = 32


def tasks():
    # two grid sizes, so the batch renderer's wall padding is exercised
    return [sample_task(seed=1), sample_task(MazeSamplerConfig(n=9, n_objects=(2, 3)), seed=2),
            sample_task(seed=3)]


def test_batch_equals_single_envs():
    ts = tasks()
    seeds = [10, 11, 12]
    batch = MazeBatch(ts, resolution=RES)
    singles = [Maze3DEnv(task=t, resolution=RES) for t in ts]
    frames, info = batch.reset(seeds=seeds)
    for b, env in enumerate(singles):
        obs, inf = env.reset(seed=seeds[b])
        np.testing.assert_array_equal(frames[b], obs)
        assert info["target"][b] == inf["target"]
    oracles = [OracleAgent(t) for t in ts]
    rng = np.random.default_rng(0)
    total = np.zeros(3)
    for t in range(60):
        # mostly oracle moves, so that targets get reached and rewards happen
        actions = np.array([o.act(p, c) if rng.random() < 0.8 else rng.integers(len(ACTIONS))
                            for o, p, c in zip(oracles, batch.poses, batch.target_cells())])
        frames, reward, term, info = batch.step(actions)
        total += reward > 0.5
        for b, env in enumerate(singles):
            obs, r, te, _, inf = env.step(int(actions[b]))
            np.testing.assert_array_equal(frames[b], obs)
            assert reward[b] == r and term[b] == te
            np.testing.assert_array_equal(info["pose"][b], inf["pose"])
            assert tuple(info["cell"][b]) == inf["cell"]
            assert info["target"][b] == inf["target"]
            assert info["target_index"][b] == inf["target_index"]
            assert info["collided"][b] == inf["collided"]
    assert total.sum() > 0  # the comparison covered goal rewards


def test_shapes_and_bad_input():
    batch = MazeBatch(tasks()[:2], resolution=RES)
    with pytest.raises(RuntimeError):
        batch.step(np.zeros(2, int))
    frames, info = batch.reset(rng=np.random.default_rng(0))
    assert frames.shape == (2, RES, RES, 3) and frames.dtype == np.uint8
    assert info["pose"].shape == (2, 3) and info["cell"].shape == (2, 2)
    for bad in (np.zeros(3, int), np.array([0, 17]), np.array([0.0, 1.0])):
        with pytest.raises(ValueError):
            batch.step(bad)
    with pytest.raises(ValueError):
        batch.reset(seeds=[1])
    with pytest.raises(ValueError):
        MazeBatch([], resolution=RES)
