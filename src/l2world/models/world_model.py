"""L2World for raw (low-dimensional) observations: paper Sec. 3.4 with appendix B.2's
raw-observation variant, trained end to end in one phase.

Interleaving: one token per time step. Token t is
    x_t = f_O(o_t) + f_A(a_t) + f_R(reset_t)                        [B, T, D]
and the sequence model's output h_t at that token predicts o_{t+1}, i.e. from
(o_1, a_1, ..., o_t, a_t). paper: separate observation and action tokens (airsoul reads the
prediction out at the action token); here: summed into one token, because it halves the
sequence length and the prediction still sees exactly (o_<=t, a_<=t). ``reset_t`` marks the
first observation of an episode inside a trajectory (the context spans episodes).

Units: observations are normalised per dimension, z = (o - OBS_MEAN) / OBS_SCALE (fixed
constants, the same for every dataset and model, so errors are comparable), and the decoder
predicts the change: z_hat_{t+1} = z_t + g_O(g_S(h_t)).
paper: a linear decoder predicts o_{t+1}; here: it predicts o_{t+1} - o_t, because a cart-pole
state moves little in tau = 0.02 s and the absolute target wastes the decoder's precision.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn as nn

from l2world.models.sequence import SequenceConfig, SequenceModel

# Per-dimension scale of (x, x_dot, theta, theta_dot): the standard deviation of each dimension
# under the noisy expert on 8k-envs-scope12 (0.27, 0.40, 0.055, 0.45; command in
# docs/metrics.md), rounded and then fixed so that errors never depend on a dataset.
OBS_MEAN = (0.0, 0.0, 0.0, 0.0)
OBS_SCALE = (0.3, 0.4, 0.05, 0.4)


@dataclass(frozen=True)
class WorldModelConfig:
    obs_dim: int = 4  # raw observation size
    n_actions: int = 2  # discrete actions
    d_model: int = 128  # D, hidden size of every module
    n_layers: int = 4  # L, sequence-model blocks
    n_heads: int = 4  # d, GSA heads
    n_slots: int = 64  # l_M, GSA memory slots per head
    chunk_size: int = 16  # GSA chunk length of the training form

    def sequence_config(self) -> SequenceConfig:
        return SequenceConfig(d_model=self.d_model, n_layers=self.n_layers, n_heads=self.n_heads,
                              n_slots=self.n_slots, chunk_size=self.chunk_size)


class LatentDecoder(nn.Module):
    """g_S: one-hidden-layer MLP with LayerNorm and a residual connection (appendix B.2)."""

    def __init__(self, d: int):
        super().__init__()
        self.norm = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, d))

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.mlp(self.norm(h))


class RawWorldModel(nn.Module):
    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.obs_enc = nn.Linear(cfg.obs_dim, d)  # f_O
        self.act_enc = nn.Embedding(cfg.n_actions, d)  # f_A: a 1-layer MLP on one-hot actions
        self.reset_enc = nn.Embedding(2, d)
        self.seq = SequenceModel(cfg.sequence_config())  # f_theta
        self.latent_dec = LatentDecoder(d)  # g_S
        self.obs_dec = nn.Linear(d, cfg.obs_dim)  # g_O
        nn.init.zeros_(self.obs_dec.weight)
        nn.init.zeros_(self.obs_dec.bias)
        self.register_buffer("obs_mean", torch.tensor(OBS_MEAN[: cfg.obs_dim]), persistent=False)
        self.register_buffer("obs_scale", torch.tensor(OBS_SCALE[: cfg.obs_dim]), persistent=False)

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_scale

    def _tokens(self, z, action, reset):
        return self.obs_enc(z) + self.act_enc(action.long()) + self.reset_enc(reset.long())

    def forward(self, obs, action, reset, state=None, mode: str = "chunk"):
        """obs [B, T, O] raw, action [B, T], reset [B, T] -> (z_hat_next [B, T, O], state).

        z_hat_next[:, t] is the normalised prediction of o_{t+1}."""
        z = self.normalise(obs)
        h, state = self.seq(self._tokens(z, action, reset), state, mode=mode)
        return z + self.obs_dec(self.latent_dec(h)), state

    @torch.no_grad()
    def step(self, obs, action, reset, state=None):
        """Recurrent form, constant memory: obs [B, O], action [B], reset [B] -> (z_hat [B, O], state)."""
        z = self.normalise(obs)
        h, state = self.seq.step(self._tokens(z, action, reset), state)
        return z + self.obs_dec(self.latent_dec(h)), state

    def config_dict(self) -> dict:
        return asdict(self.cfg)


def next_step_targets(model: RawWorldModel, obs, terminated):
    """(target z_{t+1} [B, T-1, O], valid [B, T-1]): a step whose action ended the episode has
    no successor in the data (the next row is a fresh reset), so it is not a target."""
    return model.normalise(obs[:, 1:]), ~terminated[:, :-1].bool()
