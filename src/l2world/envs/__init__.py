"""Environments: random cart-poles (``envs.cartpole``) and procedural 3-D mazes (``envs.maze``)."""

from __future__ import annotations

import gymnasium as gym

from l2world.envs.cartpole import (
    PARAM_NAMES,
    SCOPES,
    CartPoleParams,
    RandomCartPoleEnv,
    Scope,
    VectorCartPole,
    behaviour_action,
    cartpole_step,
    cartpole_terminated,
    check_params,
    expert_action,
    get_scope,
    in_scope,
    lqr_gains,
    params_env_id,
    sample_params,
)

ENV_ID = "l2world/RandomCartPole-v0"


def register_envs() -> None:
    """Register `l2world/RandomCartPole-v0` and `l2world/Maze3D-v0` with Gymnasium; calling it
    again does nothing."""
    from l2world.envs.maze import register_maze_envs

    register_maze_envs()
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="l2world.envs.cartpole.env:RandomCartPoleEnv",
        max_episode_steps=500,  # as CartPole-v1
        reward_threshold=475.0,
    )


__all__ = [
    "ENV_ID",
    "PARAM_NAMES",
    "SCOPES",
    "CartPoleParams",
    "RandomCartPoleEnv",
    "Scope",
    "VectorCartPole",
    "behaviour_action",
    "cartpole_step",
    "cartpole_terminated",
    "check_params",
    "expert_action",
    "get_scope",
    "in_scope",
    "lqr_gains",
    "params_env_id",
    "register_envs",
    "sample_params",
]
