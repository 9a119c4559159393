"""The paper's maze world: frozen tasks and their sampler, procedural textures, a Gymnasium env."""

from __future__ import annotations

import gymnasium as gym

from l2world.envs.maze.dynamics import ACTIONS, DynamicsConfig, step_pose
from l2world.envs.maze.env import Maze3DEnv, default_render_fn, render_topdown
from l2world.envs.maze.task import PALETTE, MazeSamplerConfig, MazeTask, reachable, sample_task
from l2world.envs.maze.textures import make_textures

MAZE_ENV_ID = "l2world/Maze3D-v0"


def register_maze_envs() -> None:
    """Register `l2world/Maze3D-v0` with Gymnasium; calling it again does nothing."""
    if MAZE_ENV_ID in gym.registry:
        return
    gym.register(
        id=MAZE_ENV_ID,
        entry_point="l2world.envs.maze.env:Maze3DEnv",
        max_episode_steps=10000,
    )


__all__ = [
    "ACTIONS",
    "MAZE_ENV_ID",
    "PALETTE",
    "DynamicsConfig",
    "Maze3DEnv",
    "MazeSamplerConfig",
    "MazeTask",
    "default_render_fn",
    "make_textures",
    "reachable",
    "register_maze_envs",
    "render_topdown",
    "sample_task",
    "step_pose",
]
