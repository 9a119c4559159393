"""Causal softmax self-attention and the short convolution, the two recall levers of the
sequence model (``models.sequence``: ``mixers`` and ``short_conv``).

``ShortConv`` is a depthwise causal convolution over time (kernel K, as fla's
``ShortConvolution``): y_t = sum_i w_i * x_{t-i}, per channel, followed by SiLU. It lets a key
at step t carry the content of step t-1, so one attention layer can do an induction-style
lookup: the query (o_t, a_t) finds the step j whose key holds (o_{j-1}, a_{j-1}) == (o_t, a_t)
and reads its value o_j. Its state is the last K-1 inputs, so the recurrent step equals the
chunked form exactly.

``CausalSelfAttention`` is exact attention over the whole context (optionally with RoPE). Its
state is the key/value cache of every earlier step: the training form takes a carried cache
(block recurrence: segments attend to the detached cache of the earlier segments), the step
form appends one step to it. Memory grows with the context, unlike GSA's fixed slots.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from l2world.models.base import ModelError


class ShortConv(nn.Module):
    """x [B, T, C] -> SiLU(depthwise causal conv(x)) [B, T, C]; state: last K-1 inputs."""

    def __init__(self, channels: int, kernel: int):
        super().__init__()
        if kernel < 2:
            raise ModelError(f"short_conv kernel must be >= 2 (0 turns it off), got {kernel}")
        self.kernel = kernel
        self.conv = nn.Conv1d(channels, channels, kernel, groups=channels, bias=False)

    def init_state(self, batch_size: int, device=None, dtype=torch.float32) -> torch.Tensor:
        return torch.zeros(batch_size, self.kernel - 1, self.conv.in_channels, device=device,
                           dtype=dtype)

    def forward(self, x: torch.Tensor, cache: torch.Tensor | None):
        """x [B, T, C], cache [B, K-1, C] or None (zeros) -> (y [B, T, C], new cache)."""
        if cache is None:
            cache = self.init_state(x.shape[0], x.device, x.dtype)
        full = torch.cat([cache.to(x.dtype), x], 1)  # [B, K-1+T, C]
        y = self.conv(full.transpose(1, 2)).transpose(1, 2)
        return F.silu(y), full[:, -(self.kernel - 1):]

    def step(self, x: torch.Tensor, cache: torch.Tensor | None):
        """One step x [B, C] -> (y [B, C], new cache)."""
        y, cache = self(x[:, None], cache)
        return y[:, 0], cache


def rope(x: torch.Tensor, start: int, base: float = 10_000.0) -> torch.Tensor:
    """Rotary position embedding of x [B, H, T, d] at positions start..start+T-1 (rotate-half
    layout; d even)."""
    d, T = x.shape[-1], x.shape[-2]
    inv = base ** (-torch.arange(0, d, 2, device=x.device, dtype=torch.float32) / d)
    ang = torch.arange(start, start + T, device=x.device, dtype=torch.float32)[:, None] * inv
    cos, sin = ang.cos().to(x.dtype), ang.sin().to(x.dtype)
    x1, x2 = x[..., : d // 2], x[..., d // 2:]
    return torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], -1)


class CausalSelfAttention(nn.Module):
    """x [B, T, D] -> y [B, T, D], H heads of size D // H; state (k, v, conv) with the cache
    k, v [B, H, S, d] of the S earlier steps and the short convolution's inputs (or None)."""

    def __init__(self, d_model: int, n_heads: int, use_rope: bool = True, short_conv: int = 0):
        super().__init__()
        if d_model % n_heads:
            raise ModelError(f"d_model={d_model} must be divisible by n_heads={n_heads}")
        self.n_heads, self.head_dim = n_heads, d_model // n_heads
        if use_rope and self.head_dim % 2:
            raise ModelError(f"RoPE needs an even head size, got {self.head_dim}")
        self.use_rope = use_rope
        self.qkv = nn.Linear(d_model, 3 * d_model, bias=False)
        self.conv = ShortConv(3 * d_model, short_conv) if short_conv else None
        self.o_proj = nn.Linear(d_model, d_model, bias=False)

    @torch.no_grad()
    def init_lookup(self, std: float = 0.15) -> None:
        """Start as a content lookup of the previous step (``lookup_init``): W_k = W_q (both
        N(0, std^2), large enough that an exact match stands out in the softmax at once), and
        with the short convolution, q and v read the current step and k the previous one, so
        the query (o_t, a_t) finds the keys j with (o_{j-1}, a_{j-1}) like it and reads o_j,
        what followed the earlier visit. Training is free to undo any of it."""
        D = self.n_heads * self.head_dim
        w = self.qkv.weight  # [3D, D]: q, k, v rows
        nn.init.normal_(w[:D], std=std)
        w[D:2 * D].copy_(w[:D])
        if self.conv is not None:
            kernel = self.conv.conv.weight  # [3D, 1, K]: y_t = sum_i w[K-1-i] x_{t-i}
            kernel.zero_()
            kernel[:D, 0, -1] = 1.0
            kernel[D:2 * D, 0, -2] = 1.0
            kernel[2 * D:, 0, -1] = 1.0

    @torch.no_grad()
    def attention_probs(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, T, D] (the layer's input) -> the attention weights [B, H, T, T] of a pass from
        a fresh state (diagnostics: ``benchmark/maze_attention_probe.py``)."""
        B, T, _ = x.shape
        qkv = self.qkv(x)
        if self.conv is not None:
            qkv, _ = self.conv(qkv, None)
        q, k, _ = qkv.view(B, T, 3, self.n_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        if self.use_rope:
            q, k = rope(q, 0), rope(k, 0)
        logits = q @ k.mT / self.head_dim ** 0.5
        causal = torch.ones(T, T, dtype=torch.bool, device=x.device).tril()
        return logits.masked_fill(~causal, float("-inf")).softmax(-1)

    def init_state(self, batch_size: int, device=None, dtype=torch.float32):
        H, d = self.n_heads, self.head_dim
        empty = torch.zeros(batch_size, H, 0, d, device=device, dtype=dtype)
        conv = self.conv.init_state(batch_size, device, dtype) if self.conv else None
        return (empty, empty.clone(), conv)

    def forward(self, x: torch.Tensor, state=None, mode: str = "chunk"):
        """x [B, T, D], state (cache of earlier steps) or None -> (y [B, T, D], new state).
        ``mode`` is accepted for the mixer interface; exact attention has one form."""
        B, T, _ = x.shape
        if state is None:
            state = self.init_state(B, x.device, x.dtype)
        k_cache, v_cache, conv = state
        qkv = self.qkv(x)
        if self.conv is not None:
            qkv, conv = self.conv(qkv, conv)
        q, k, v = qkv.view(B, T, 3, self.n_heads, self.head_dim).permute(2, 0, 3, 1, 4)
        S = k_cache.shape[2]
        if self.use_rope:
            q, k = rope(q, S), rope(k, S)
        k, v = torch.cat([k_cache.to(k.dtype), k], 2), torch.cat([v_cache.to(v.dtype), v], 2)
        if S == 0:
            o = F.scaled_dot_product_attention(q, k, v, is_causal=True)
        else:  # query i (absolute S + i) sees keys j <= S + i
            mask = torch.ones(T, S + T, dtype=torch.bool, device=x.device).tril(S)
            o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        y = self.o_proj(o.transpose(1, 2).reshape(B, T, -1))
        return y, (k, v, conv)

    def step(self, x: torch.Tensor, state):
        """One step x [B, D] -> (y [B, D], state with this step appended to the cache)."""
        y, state = self(x[:, None], state)
        return y[:, 0], state
