"""Softmax-attention baselines for ``l2world bench model``, sized like our GSA models: a causal
attention layer (the token mixer GSA replaces) and a pre-norm transformer with a KV cache laid
out like ``SequenceModel`` (LayerNorm, mixer, LayerNorm, MLP of hidden width D).

Attention is torch's ``scaled_dot_product_attention``; the cache is preallocated so that a step
writes one position instead of concatenating (O(T) copies per step would flatter GSA).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

Cache = list[dict]  # per layer: {"k": [B, H, capacity, K], "v": [B, H, capacity, K], "len": int}


class CausalAttention(nn.Module):
    """x [B, T, D] -> y [B, T, D]: H heads of size D // H, causal softmax attention."""

    def __init__(self, d_model: int, n_heads: int):
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model={d_model} must be divisible by n_heads={n_heads}")
        self.n_heads = n_heads
        self.qkv = nn.Linear(d_model, 3 * d_model, bias=False)
        self.o_proj = nn.Linear(d_model, d_model, bias=False)

    def _heads(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """x [B, T, D] -> q, k, v [B, H, T, K]."""
        B, T, _ = x.shape
        return tuple(y.view(B, T, self.n_heads, -1).transpose(1, 2)
                     for y in self.qkv(x).chunk(3, dim=-1))

    def _out(self, o: torch.Tensor) -> torch.Tensor:
        """o [B, H, T, K] -> [B, T, D]."""
        return self.o_proj(o.transpose(1, 2).flatten(-2))

    def forward(self, x: torch.Tensor, capacity: int | None = None):
        """Whole sequence; with `capacity`, also the KV cache of its T positions (room for
        `capacity` in all)."""
        q, k, v = self._heads(x)
        y = self._out(F.scaled_dot_product_attention(q, k, v, is_causal=True))
        if capacity is None:
            return y, None
        B, H, T, K = k.shape
        cache = {"k": k.new_zeros(B, H, capacity, K), "v": v.new_zeros(B, H, capacity, K), "len": T}
        cache["k"][:, :, :T], cache["v"][:, :, :T] = k, v
        return y, cache

    def step(self, x: torch.Tensor, cache: dict) -> torch.Tensor:
        """x [B, D]; appends this position's k, v to `cache` in place."""
        q, k, v = self._heads(x.unsqueeze(1))
        n = cache["len"]
        cache["k"][:, :, n], cache["v"][:, :, n] = k[:, :, 0], v[:, :, 0]
        cache["len"] = n + 1
        o = F.scaled_dot_product_attention(q, cache["k"][:, :, :n + 1], cache["v"][:, :, :n + 1])
        return self._out(o)[:, 0]


class _Block(nn.Module):
    def __init__(self, d_model: int, n_heads: int):
        super().__init__()
        self.mixer_norm, self.mlp_norm = nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.mixer = CausalAttention(d_model, n_heads)
        self.mlp = nn.Sequential(nn.Linear(d_model, d_model), nn.GELU(),
                                 nn.Linear(d_model, d_model))


class KVTransformer(nn.Module):
    """[B, T, D] -> [B, T, D] with L blocks; ``prefill`` builds the cache, ``step`` extends it."""

    def __init__(self, d_model: int, n_heads: int, n_layers: int):
        super().__init__()
        self.blocks = nn.ModuleList(_Block(d_model, n_heads) for _ in range(n_layers))
        self.norm = nn.LayerNorm(d_model)

    def prefill(self, x: torch.Tensor, capacity: int) -> tuple[torch.Tensor, Cache]:
        cache = []
        for b in self.blocks:
            y, c = b.mixer(b.mixer_norm(x), capacity)
            x = x + y
            x = x + b.mlp(b.mlp_norm(x))
            cache.append(c)
        return self.norm(x), cache

    def step(self, x: torch.Tensor, cache: Cache) -> torch.Tensor:
        """x [B, D] -> y [B, D]; the cache grows by one position per layer."""
        for b, c in zip(self.blocks, cache):
            x = x + b.mixer.step(b.mixer_norm(x), c)
            x = x + b.mlp(b.mlp_norm(x))
        return self.norm(x)


def cache_bytes(cache: Cache) -> int:
    """Bytes of the filled part of the cache (k and v of every stored position, every layer)."""
    return sum(2 * c["k"][:, :, :c["len"]].numel() * c["k"].element_size() for c in cache)
