"""A plain causal transformer world model on raw vectors: the baseline a user would pick
instead of a linear-time model (issue 18's ``--model transformer``).

The same tokens, decoder, loss and errors as ``l2world-raw`` (``models.world_model``); only the
sequence model differs: every block's mixer is exact causal softmax attention (RoPE by
default, optionally the short convolution on q, k, v), with a key/value cache as its state, so
``step`` costs O(context) per step and the memory grows with the context.
"""

from __future__ import annotations

from dataclasses import dataclass

from l2world.models.base import ModelError, register
from l2world.models.sequence import SequenceConfig
from l2world.models.world_model import L2WORLD_SIZES, RawWorldModel


@dataclass(frozen=True, kw_only=True)
class TransformerConfig:
    d_model: int = 128  # D
    n_layers: int = 4  # attention + MLP blocks
    n_heads: int = 4  # head size D // H
    short_conv: int = 0  # causal depthwise conv kernel on q, k, v (0: off)
    rope: bool = True  # rotary position embedding (False: no positions, NoPE)
    lookup_init: bool = False  # start as a lookup of the previous step (models.attention)
    recall_head: bool = False  # the copy path of models/recall.py, as in l2world-raw

    def __post_init__(self):
        for k in ("d_model", "n_layers", "n_heads"):
            if getattr(self, k) < 1:
                raise ModelError(f"model.{k} must be >= 1, got {getattr(self, k)}")
        if self.d_model % self.n_heads:
            raise ModelError(f"model.d_model={self.d_model} must be divisible by "
                             f"model.n_heads={self.n_heads}")
        self.sequence_config()

    def sequence_config(self, chunk_size: int = 16) -> SequenceConfig:
        return SequenceConfig(d_model=self.d_model, n_layers=self.n_layers, n_heads=self.n_heads,
                              mixers="a" * self.n_layers, short_conv=self.short_conv,
                              rope=self.rope, lookup_init=self.lookup_init,
                              chunk_size=chunk_size)


@register("transformer")
class TransformerWorldModel(RawWorldModel):
    """``l2world-raw`` with exact attention in every layer."""

    Config = TransformerConfig
    # L2World's sizes at every preset, without GSA's slots
    presets = {p: {k: v for k, v in sizes.items() if k != "n_slots"}
               for p, sizes in L2WORLD_SIZES.items()}

    def memory_features(self, state):
        raise ModelError("model 'transformer' has no fixed-size memory (a key/value cache): "
                         "diagnose memory-map needs a recurrent model")
