"""A world model in one file (docs/model.md, "Add a world model"): a GRU over o_t, a_t and
the episode mark, predicting the change of o_{t+1}. Importing this file registers "toy"."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from l2world.models.base import ModelError, register
from l2world.models.codec import CodecWorldModel


@dataclass(frozen=True)
class ToyConfig:
    hidden: int = 128  # GRU width (Dreamer has a `hidden` too: each model has its own sizes)

    def __post_init__(self):
        if self.hidden < 1:
            raise ModelError(f"model.hidden must be >= 1, got {self.hidden}")


@register("toy")
class ToyWorldModel(CodecWorldModel):
    """o_hat_{t+1} = o_t + head(h_t), h_t = GRU(h_{t-1}, [o_t, onehot(a_t), reset_t]), on raw
    vectors or VAE latents (CodecWorldModel: inputs, metrics and feedback as L2World's)."""

    Config = ToyConfig
    # sizes at each preset it supports (run_config.py adds the data and optimizer keys)
    presets = {"cartpole": {}, "tiny": {"hidden": 8}, "maze-tiny": {"hidden": 8}}
    default_preset = "cartpole"

    def __init__(self, cfg: ToyConfig, spec, chunk_size: int = 16):
        super().__init__(cfg, spec)
        O = self.codec.size  # the size of o_t in model units
        self.gru = nn.GRU(O + spec.n_actions + 1, cfg.hidden, batch_first=True)
        self.head = nn.Linear(cfg.hidden, O)

    def _predict(self, o, x: dict, h):
        """o [B, T, O] in model units, x {key: [B, T, ...]}, h [1, B, H] or None ->
        (o_hat_{t+1} [B, T, O], h)."""
        a = F.one_hot(x[self.spec.action_key].long(), self.spec.n_actions).float()
        reset = self.flag(x, self.spec.reset_key)[..., None].float()
        out, h = self.gru(torch.cat([o, a, reset], -1), h)
        return o + self.head(out), h

    def loss(self, batch: dict, state):
        """batch [B, L+1, ...] -> (MSE of o_{t+1} over the B x L positions, logs, h)."""
        o = self.codec.observation(batch)
        pred, h = self._predict(o[:, :-1], {k: v[:, :-1] for k, v in batch.items()}, state)
        keep = ~self.flag(batch, self.spec.terminated_key)[:, :-1]  # no target after an end
        per = ((pred - o[:, 1:]) ** 2).mean(-1) * keep
        return per.sum() / per.numel(), {}, h

    @torch.no_grad()
    def step(self, x: dict, state=None):
        """x_t {key: [B, ...]} -> (o_hat_{t+1} [B, O], h)."""
        pred, h = self._predict(self.codec.observation(x)[:, None],
                                {k: v[:, None] for k, v in x.items()}, state)
        return pred[:, 0], h
