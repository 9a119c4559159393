import dataclasses
import json
import math

import numpy as np
import pytest

from l2world.envs.maze.task import PALETTE, MazeSamplerConfig, MazeTask, reachable, sample_task

SEEDS = range(12)


def test_sampler_is_deterministic_and_seeds_differ():
    assert sample_task(seed=3) == sample_task(seed=3)
    assert sample_task(seed=3).task_id == sample_task(seed=3).task_id
    assert len({sample_task(seed=s).task_id for s in SEEDS}) == len(SEEDS)


@pytest.mark.parametrize("seed", SEEDS)
def test_sampled_task_ranges_and_reachability(seed):
    cfg = MazeSamplerConfig()
    task = sample_task(cfg, seed)
    grid = task.grid_array()
    assert grid.shape == (15, 15) and grid.dtype == np.int8
    assert grid[0].all() and grid[-1].all() and grid[:, 0].all() and grid[:, -1].all()
    start_cell = task.cell_of(*task.start[:2])
    assert reachable(grid, start_cell).sum() == (grid == 0).sum()
    assert grid[1:-1, 1:-1].mean() <= cfg.wall_density[1] + 1e-9
    assert 1.5 <= task.cell_size <= 4.5 and 2 <= task.ceiling_height <= 6
    assert 1.6 - 0.1 <= task.camera_height < task.ceiling_height
    assert 0.3 * math.pi <= task.fov <= 0.8 * math.pi
    assert 5 <= len(task.objects) <= 15
    assert len({o[:2] for o in task.objects}) == len(task.objects)
    assert all(tuple(o[2:]) in PALETTE for o in task.objects)
    assert start_cell not in {o[:2] for o in task.objects}
    tex = np.array(task.wall_texture)
    assert (tex[grid == 1] >= 0).all() and (tex[grid == 0] == -1).all()
    assert len(set(tex[grid == 1].tolist())) > 20  # one texture per wall cell, not one per maze
    x, y = task.cell_centre(*start_cell)
    assert (x, y) == pytest.approx(task.start[:2])


def test_homogeneous_varies_only_topology():
    cfg = MazeSamplerConfig(homogeneous=True)
    a, b = sample_task(cfg, 0), sample_task(cfg, 1)
    assert a.grid != b.grid
    for name in ("cell_size", "ceiling_height", "camera_height", "fov", "ground_texture"):
        assert getattr(a, name) == getattr(b, name)
    assert len(a.objects) == len(b.objects)
    assert {v for row in a.wall_texture for v in row} == {-1, 0}


def test_json_round_trip_and_stable_id():
    task = sample_task(seed=5)
    text = task.to_json()
    back = MazeTask.from_json(text)
    assert back == task and back.task_id == task.task_id
    assert json.loads(text)["task_id"] == task.task_id
    data = task.to_dict()
    data.pop("task_id")
    assert MazeTask(**data).task_id == task.task_id  # id is recomputed from the fields
    moved = dataclasses.replace(task, seed=99, task_id="")
    assert moved.task_id != task.task_id


def _bad(task: MazeTask, **changes) -> None:
    data = task.to_dict()
    data.update(changes, task_id="")
    MazeTask.from_dict(data)


@pytest.mark.parametrize(
    "field, change",
    [
        ("fov", {"fov": math.pi}),
        ("fov", {"fov": 0.0}),
        ("camera_height", {"camera_height": 7.0, "ceiling_height": 3.0}),
        ("cell_size", {"cell_size": -1.0}),
        ("ground_texture", {"ground_texture": -2}),
    ],
)
def test_bad_scalars_are_rejected_naming_the_field(field, change):
    with pytest.raises(ValueError, match=field):
        _bad(sample_task(seed=0), **change)


def test_bad_structures_are_rejected_naming_the_field():
    task = sample_task(seed=0)
    grid = [list(row) for row in task.grid]
    free = [(r, c) for r, row in enumerate(grid) for c, v in enumerate(row) if v == 0]
    too_many = tuple((r, c, i, 0, 0) for i, (r, c) in enumerate(free)) + ((1, 1, 9, 9, 9),)
    with pytest.raises(ValueError, match="objects"):
        _bad(task, objects=too_many)
    obj = task.objects[0]
    with pytest.raises(ValueError, match="objects"):
        _bad(task, objects=(obj, (*task.objects[1][:2], *obj[2:])))  # same colour twice
    with pytest.raises(ValueError, match="start"):
        _bad(task, start=(*task.cell_centre(*obj[:2]), 0.0))  # start on an object
    holed = [row[:] for row in grid]
    holed[0][3] = 0
    with pytest.raises(ValueError, match="grid"):
        _bad(task, grid=holed)
    with pytest.raises(ValueError, match="task_id"):
        MazeTask.from_dict({**task.to_dict(), "task_id": "0" * 16})
    with pytest.raises(ValueError, match="unknown"):
        MazeTask.from_dict({**task.to_dict(), "colour": 1})


@pytest.mark.parametrize(
    "field, kwargs",
    [("n", {"n": 14}), ("fov", {"fov": (0.1, 4.0)}), ("n_objects", {"n_objects": (5, 16)}),
     ("wall_density", {"wall_density": (0.4, 0.2)})],
)  # fmt: skip
def test_bad_sampler_config_rejected(field, kwargs):
    with pytest.raises(ValueError, match=field):
        MazeSamplerConfig(**kwargs)
