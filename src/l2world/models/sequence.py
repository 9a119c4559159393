"""Sequence model: a pre-norm stack of token-mixer + MLP blocks over [B, T, D] inputs.

The mixer of each block is Gated Slot Attention (``g``) or exact causal softmax attention
(``a``, ``models.attention``), as ``mixers`` spells per layer ("" = all GSA, L2World; "ga" =
a hybrid; "aa" = a transformer). ``short_conv`` puts a depthwise causal convolution on every
mixer's q, k, v (the induction-lookup lever, models.attention); ``gate_half_lives`` spreads the
GSA forget gates' initial half-lives (``GatedSlotAttention.init_half_lives``).

It maps already-embedded inputs to features of the same width; what the tokens are and what is
predicted from the features belongs to the caller. ``forward`` is the training path (chunk-wise
and optionally continued from a carried state, for block recurrence); ``step`` the inference path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn

from l2world.models.attention import CausalSelfAttention
from l2world.models.base import ModelError
from l2world.models.gsa import GatedSlotAttention
from l2world.models.ops.gsa.naive import State


@dataclass(frozen=True, kw_only=True)
class SequenceConfig:
    d_model: int = 128  # D: width of the residual stream (input and output features)
    n_layers: int = 4  # L: number of GSA + MLP blocks
    n_heads: int = 4  # H: GSA heads; head size K = V = D // H
    n_slots: int = 64  # M: memory slots per head (the recurrent state is H * M * (K + V) per layer)
    mlp_hidden: int | None = None  # MLP hidden width; None means d_model
    gate_logit_normalizer: float = 8.0  # tau in g = logsigmoid(W_f x) / tau (8 as in fla)
    chunk_size: int = 16  # C: tokens per chunk in the chunk-wise training path (speed/memory only)
    long_memory_heads: int = 0  # heads per layer whose forget gates start near 1 (GSA docstring)
    long_memory_bias: float = 6.0  # their initial gate-logit bias
    mixers: str = ""  # one letter per layer: g = GSA, a = causal softmax attention; "" = all g
    short_conv: int = 0  # kernel of the causal depthwise conv on q, k, v (fla: 4); 0 = off
    gate_half_lives: tuple[float, float] | None = None  # GSA slots' initial half-life range
    rope: bool = True  # RoPE in the attention layers
    lookup_init: bool = False  # attention layers start as a lookup of the previous step

    def __post_init__(self):
        pattern = self.mixers or "g" * self.n_layers
        if len(pattern) != self.n_layers or set(pattern) - {"g", "a"}:
            raise ModelError(f"model.mixers={self.mixers!r} must have one letter per layer "
                             f"({self.n_layers}), each g (GSA) or a (attention)")
        if self.short_conv == 1 or self.short_conv < 0:
            raise ModelError(f"model.short_conv must be 0 (off) or >= 2, got {self.short_conv}")

    @property
    def pattern(self) -> str:
        return self.mixers or "g" * self.n_layers


def lever_options(cfg) -> dict:
    """The recall levers of a model config that carries them (fields ``mixers``, ``short_conv``,
    ``gate_half_life_min/max``, ``rope``) as ``SequenceConfig`` keywords; checks that the two
    half-life bounds are set together."""
    lo, hi = cfg.gate_half_life_min, cfg.gate_half_life_max
    if (lo > 0) != (hi > 0):
        raise ModelError("model.gate_half_life_min and model.gate_half_life_max are set "
                         "together (both > 0) or not at all")
    return dict(mixers=cfg.mixers, short_conv=cfg.short_conv, rope=cfg.rope,
                lookup_init=cfg.lookup_init,
                gate_half_lives=(lo, hi) if lo > 0 else None)


def detach_state(state):
    """The same (nested list/tuple of) state tensors, cut from the autograd graph."""
    if state is None:
        return None
    if isinstance(state, torch.Tensor):
        return state.detach()
    return type(state)(detach_state(x) for x in state)


class Block(nn.Module):
    """x -> x + GSA(LN(x)) -> x + MLP(LN(x)); x [B, T, D] or [B, D] (step)."""

    def __init__(self, cfg: SequenceConfig, kind: str = "g"):
        super().__init__()
        hidden = cfg.mlp_hidden or cfg.d_model
        self.mixer_norm = nn.LayerNorm(cfg.d_model)
        if kind == "a":
            self.mixer = CausalSelfAttention(cfg.d_model, cfg.n_heads, cfg.rope, cfg.short_conv)
        else:
            self.mixer = GatedSlotAttention(cfg.d_model, cfg.n_heads, cfg.n_slots,
                                            cfg.gate_logit_normalizer, cfg.chunk_size,
                                            cfg.short_conv)
        self.mlp_norm = nn.LayerNorm(cfg.d_model)
        self.mlp = nn.Sequential(
            nn.Linear(cfg.d_model, hidden), nn.GELU(), nn.Linear(hidden, cfg.d_model))

    def forward(self, x, state: State | None, mode: str):
        y, state = self.mixer(self.mixer_norm(x), state, mode)
        x = x + y
        return x + self.mlp(self.mlp_norm(x)), state

    def step(self, x, state: State | None):
        y, state = self.mixer.step(self.mixer_norm(x), state)
        x = x + y
        return x + self.mlp(self.mlp_norm(x)), state


class SequenceModel(nn.Module):
    """[B, T, D] -> [B, T, D]; state is a list with one (hk, hv) per layer."""

    def __init__(self, config: SequenceConfig | None = None):
        super().__init__()
        self.config = config = config or SequenceConfig()
        self.blocks = nn.ModuleList(Block(config, kind) for kind in config.pattern)
        self.norm = nn.LayerNorm(config.d_model)
        self.apply(self._init_weights)
        # GPT-2: residual-branch outputs scaled by 1/sqrt(2L), so the stream's variance at
        # initialisation does not grow with depth
        for block in self.blocks:
            for out in (block.mixer.o_proj, block.mlp[-1]):
                nn.init.normal_(out.weight, std=0.02 / math.sqrt(2 * config.n_layers))
            if isinstance(block.mixer, CausalSelfAttention) and config.lookup_init:
                block.mixer.init_lookup()
            if not isinstance(block.mixer, GatedSlotAttention):
                continue
            if config.long_memory_heads:
                block.mixer.init_long_memory(config.long_memory_heads, config.long_memory_bias)
            if config.gate_half_lives:
                block.mixer.init_half_lives(*config.gate_half_lives)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)

    def init_state(self, batch_size: int, device=None, dtype=torch.float32) -> list:
        return [b.mixer.init_state(batch_size, device, dtype) for b in self.blocks]

    def forward(
        self, x: torch.Tensor, state: list[State] | None = None, mode: str = "chunk"
    ) -> tuple[torch.Tensor, list[State]]:
        """x [B, T, D]; state from the previous segment (None: zeros) -> (y [B, T, D], final
        state: per layer the GSA memory (hk, hv), or an attention layer's key/value cache,
        each with the short convolution's inputs when on). For block recurrence pass
        ``detach_state(state)`` into the next segment."""
        state = state or [None] * len(self.blocks)
        new_state = []
        for block, s in zip(self.blocks, state):
            x, s = block(x, s, mode)
            new_state.append(s)
        return self.norm(x), new_state

    def step(
        self, x: torch.Tensor, state: list[State] | None = None
    ) -> tuple[torch.Tensor, list[State]]:
        """One token x [B, D] -> (y [B, D], new state), constant memory in the sequence length."""
        state = state or [None] * len(self.blocks)
        new_state = []
        for block, s in zip(self.blocks, state):
            x, s = block.step(x, s)
            new_state.append(s)
        return self.norm(x), new_state
