"""Shared fixtures' builders: the tiniest datasets and runs."""

from pathlib import Path

from l2world.data.generate import generate_cartpole
from l2world.train.config import RunConfig, build_run_config


def tiny_dataset(root: Path, name: str = "4-envs", scale: float = 1 / 4000) -> Path:
    return generate_cartpole(name, root / name, scale, shard_traj=8, progress=False)


def tiny_config(model: str = "l2world-raw", presets=("cartpole", "tiny"), **overrides
                ) -> RunConfig:
    return build_run_config(model, presets, overrides)
