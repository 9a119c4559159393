"""L2World for raw (low-dimensional) observations: paper Sec. 3.4 with appendix B.2's
raw-observation variant, trained end to end in one phase.

Interleaving: one token per time step. Token t is
    x_t = f_O(o_t) + f_A(a_t) + f_R(reset_t)                        [B, T, D]
and the sequence model's output h_t at that token predicts o_{t+1}, i.e. from
(o_1, a_1, ..., o_t, a_t). paper: separate observation and action tokens (airsoul reads the
prediction out at the action token); here: summed into one token, because it halves the
sequence length and the prediction still sees exactly (o_<=t, a_<=t). ``reset_t`` marks the
first observation of an episode inside a trajectory (the context spans episodes).

Units: observations are normalised per dimension, z = (o - mean) / scale, with the constants
of the dataset's spec (``data.spec``: fixed per family, so errors are comparable across
datasets and models; ``models/codec.py``'s ``RawCodec``, shared with the baselines), and the
decoder predicts the change: z_hat_{t+1} = z_t + g_O(g_S(h_t)).
paper: a linear decoder predicts o_{t+1}; here: it predicts o_{t+1} - o_t, because a cart-pole
state moves little in tau = 0.02 s and the absolute target wastes the decoder's precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn

from l2world.data.spec import DataSpec
from l2world.models.base import ModelError, register
from l2world.models.codec import CodecWorldModel
from l2world.models.recall import RecallHead
from l2world.models.sequence import SequenceConfig, SequenceModel, lever_options


def _positive(cfg, *names):
    for name in names:
        if getattr(cfg, name) < 1:
            raise ModelError(f"model.{name} must be >= 1, got {getattr(cfg, name)}")


@dataclass(frozen=True, kw_only=True)
class WorldModelConfig:
    d_model: int = 128  # D, hidden size of every module
    n_layers: int = 4  # L, sequence-model blocks
    n_heads: int = 4  # d, GSA heads
    n_slots: int = 64  # l_M, GSA memory slots per head
    # the recall levers (models.sequence, docs/model.md); the defaults are the paper's L2World
    mixers: str = ""  # per layer g (GSA) or a (causal softmax attention): "ga" is a hybrid
    short_conv: int = 0  # causal depthwise conv kernel on every mixer's q, k, v (fla: 4)
    gate_half_life_min: float = 0.0  # > 0: GSA slots start at half-lives spread from this ...
    gate_half_life_max: float = 0.0  # ... to this many steps (log-uniform per head)
    rope: bool = True  # RoPE in the attention layers
    lookup_init: bool = False  # attention layers start as a lookup of the previous step
    recall_head: bool = False  # a copy path from what followed earlier matching steps (recall.py)

    def __post_init__(self):
        _positive(self, "d_model", "n_layers", "n_heads", "n_slots")
        if self.d_model % self.n_heads:
            raise ModelError(f"model.d_model={self.d_model} must be divisible by "
                             f"model.n_heads={self.n_heads}")
        self.sequence_config()  # checks the levers

    def sequence_config(self, chunk_size: int = 16) -> SequenceConfig:
        return SequenceConfig(d_model=self.d_model, n_layers=self.n_layers, n_heads=self.n_heads,
                              n_slots=self.n_slots, chunk_size=chunk_size,
                              **lever_options(self))


def gsa_memory_features(state, pattern: str) -> dict[int, torch.Tensor]:
    """The memory phi_t of every GSA layer of a ``SequenceModel`` state (per layer hk
    [B, H, K, M], hv [B, H, M, V], then the short convolution's inputs when on), flattened:
    {l (1-based): [B, H*M*(K+V)]}. ``pattern``: the model's mixers per layer
    (``SequenceConfig.pattern``); attention layers (a cache that grows with the context, no
    fixed-size memory) are left out."""
    return {i + 1: torch.cat([s[0].flatten(1), s[1].flatten(1)], 1).float()
            for i, (s, kind) in enumerate(zip(state, pattern)) if kind == "g"}


class LatentDecoder(nn.Module):
    """g_S: one-hidden-layer MLP with LayerNorm and a residual connection (appendix B.2)."""

    def __init__(self, d: int):
        super().__init__()
        self.norm = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, d))

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.mlp(self.norm(h))


# D, L, d, l_M at each preset (run_config.py: its data, optim and runtime keys); cartpole is
# the paper's cart-pole scale (the Config defaults), maze-paper its maze scale (appendix B.2)
L2WORLD_SIZES: dict[str, dict] = {
    "cartpole": {},
    "cpu": dict(d_model=64, n_layers=2, n_heads=4, n_slots=32),
    "tiny": dict(d_model=16, n_layers=1, n_heads=2, n_slots=8),
    "maze-paper": dict(d_model=1024, n_layers=18, n_heads=32, n_slots=64),
    "maze-cpu": dict(d_model=128, n_layers=3, n_heads=4, n_slots=64),
    "maze-tiny": dict(d_model=16, n_layers=1, n_heads=2, n_slots=8),
    "maze-raw-cpu": dict(d_model=128, n_layers=2, n_heads=4, n_slots=64),
}


@register("l2world-raw")
class RawWorldModel(CodecWorldModel):
    """L2World on raw state vectors: one token per step, trained end to end."""

    Config = WorldModelConfig
    presets, default_preset = L2WORLD_SIZES, "cartpole"

    def __init__(self, cfg: WorldModelConfig, spec: DataSpec, chunk_size: int = 16):
        super().__init__(cfg, spec)  # self.codec: a RawCodec (normalisation, metrics, feedback)
        d, obs_dim = cfg.d_model, spec.obs_shape[0]
        self.obs_enc = nn.Linear(obs_dim, d)  # f_O
        self.act_enc = nn.Embedding(spec.n_actions, d)  # f_A: a 1-layer MLP on one-hot actions
        self.reset_enc = nn.Embedding(2, d)
        self.seq = SequenceModel(cfg.sequence_config(chunk_size))  # f_theta
        self.latent_dec = LatentDecoder(d)  # g_S
        self.obs_dec = nn.Linear(d, obs_dim)  # g_O
        self.recall = RecallHead(obs_dim, spec.n_actions) if cfg.recall_head else None
        nn.init.zeros_(self.obs_dec.weight)
        nn.init.zeros_(self.obs_dec.bias)

    @classmethod
    def check_spec(cls, spec: DataSpec, use: str) -> None:
        if spec.obs_kind != "raw" or len(spec.obs_shape) != 1:
            raise ModelError(f"l2world-raw needs raw vector observations, the data holds "
                             f"{spec.obs_kind} {list(spec.obs_shape)}")

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        """z = (o - mean) / scale with the spec's constants."""
        return self.codec.normalise(obs)

    def _inputs(self, x: dict):
        s = self.spec
        reset = x[s.reset_key] if s.reset_key else torch.zeros_like(x[s.action_key])
        return x[s.obs_key], x[s.action_key], reset

    def _tokens(self, z, action, reset):
        return self.obs_enc(z) + self.act_enc(action.long()) + self.reset_enc(reset.long())

    def forward(self, obs, action, reset, state=None, mode: str = "chunk"):
        """obs [B, T, O] raw, action [B, T], reset [B, T] -> (z_hat_next [B, T, O], state).

        z_hat_next[:, t] is the normalised prediction of o_{t+1}."""
        z = self.normalise(obs)
        seq_state, recall_state = self._split(state)
        h, seq_state = self.seq(self._tokens(z, action, reset), seq_state, mode=mode)
        return self._recall(z, action, z + self.obs_dec(self.latent_dec(h)), seq_state,
                            recall_state)

    def _split(self, state):
        """The model's state -> (the sequence model's, the recall head's): with the recall
        head on, the state is the pair; without, the sequence model's alone."""
        if self.recall is None:
            return state, None
        return state if state is not None else (None, None)

    def _recall(self, z, action, base, seq_state, recall_state):
        if self.recall is None:
            return base, seq_state
        pred, recall_state = self.recall(z, action, base, recall_state)
        return pred, (seq_state, recall_state)

    def loss(self, batch: dict, state):
        """Normalised MSE of o_{t+1}, averaged over the segment's B x L positions with invalid
        targets counted as 0: a step whose action ended the episode has no successor in the
        data (the next row is a fresh reset). Dividing by B x L, not by the valid count, makes
        the loss of a batch the mean of the losses of its parts (segments, ranks)."""
        obs, action, reset = self._inputs(batch)
        pred, state = self(obs[:, :-1], action[:, :-1], reset[:, :-1], state)
        target = self.normalise(obs[:, 1:])
        valid = self._valid(batch, slice(0, -1), pred.shape[:2])
        err = ((pred - target) ** 2).mean(-1)
        loss = (err * valid).sum() / valid.numel()
        return loss, {}, state

    def _valid(self, x: dict, t, shape) -> torch.Tensor:
        key = self.spec.terminated_key
        if key is None:
            return torch.ones(shape, dtype=torch.float32, device=self.codec.obs_mean.device)
        return (~x[key][:, t].bool()).float()

    @torch.no_grad()
    def step(self, x: dict, state=None):
        """Recurrent form, constant memory: x_t {obs [B, O], action [B], reset [B]} ->
        (z_hat of o_{t+1} [B, O] normalised, state)."""
        obs, action, reset = self._inputs(x)
        z = self.normalise(obs)
        seq_state, recall_state = self._split(state)
        h, seq_state = self.seq.step(self._tokens(z, action, reset), seq_state)
        pred, state = self._recall(z[:, None], action[:, None],
                                   (z + self.obs_dec(self.latent_dec(h)))[:, None], seq_state,
                                   recall_state)
        return pred[:, 0], state

    def memory_features(self, state) -> dict[int, torch.Tensor]:
        return gsa_memory_features(self._split(state)[0], self.seq.config.pattern)
