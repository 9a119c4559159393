"""Shared fixtures' builders: the tiniest datasets and runs."""

from pathlib import Path

from l2world.data.generate import generate_cartpole
from l2world.run_config import RunConfig, build_run_config


def tiny_dataset(root: Path, name: str = "4-envs", scale: float = 1 / 4000) -> Path:
    return generate_cartpole(name, root / name, scale, shard_traj=8, progress=False)


def tiny_config(model: str = "l2world-raw", presets=("cartpole", "tiny"), **overrides
                ) -> RunConfig:
    return build_run_config(model, presets, overrides)


def tiny_topdown_raw(root: Path) -> tuple[Path, Path, Path]:
    """(training set, its unseen eval set, a 2-step l2world-raw run on it): 5 x 5 top-down
    windows of 7 x 7 mazes as raw cell colours, 4 x 40 steps."""
    from l2world.data.maze_sets import custom_name, eval_name
    from l2world.data.maze_topdown import generate_topdown
    from l2world.train.trainer import train
    name = custom_name(4, 40, 160, maze_size=7)
    data = generate_topdown(name, root / "d", progress=False, view="topdown-raw", window=5)
    ev = generate_topdown(eval_name(name, "unseen"), root / "u", progress=False,
                          view="topdown-raw", window=5)
    cfg = build_run_config("l2world-raw", ["tiny"], ["seq_len=0", "segment_len=20",
                                                      "max_steps=2", "threads=1"])
    return data, ev, train(cfg, data, root / "run", progress=False)
