"""Gated Slot Attention token mixer (Zhang et al. 2024, arXiv:2409.07146), after fla's
GatedSlotAttention layer (swish feature maps, per-head RMSNorm; optionally fla's short
convolution on q, k, v, ``short_conv``).

Each head keeps M slots, a bounded memory: per token every slot forgets by alpha_t = exp(g_t) and
takes the fresh (k_t, v_t) with strength s_t = 1 - alpha_t; a query reads the slots with a softmax
over their keys. ``forward`` runs a whole sequence (chunk-wise, or the naive reference);
``step`` runs one token with the same weights and constant memory.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from l2world.models.attention import ShortConv
from l2world.models.base import ModelError
from l2world.models.ops import gsa_naive, gsa_step
from l2world.models.ops.gsa import gsa_chunkwise
from l2world.models.ops.gsa.naive import State

_MODES = ("chunk", "naive")


class GatedSlotAttention(nn.Module):
    """x [B, T, D] -> y [B, T, D], with H heads of size K = V = D // H and M slots per head.

    gate_logit_normalizer tau: g = logsigmoid(W_f x) / tau keeps the forget gates close to 1
    (8 as in fla), so that slots remember over long spans from initialisation on.
    short_conv K (0: off): a depthwise causal convolution of kernel K on the projected q, k, v
    (fla's ``ShortConvolution``), so a slot can be keyed by the previous step's content; the
    state then also holds the last K-1 projected inputs, and ``step`` stays exact.
    """

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        n_slots: int,
        gate_logit_normalizer: float = 8.0,
        chunk_size: int = 16,
        short_conv: int = 0,
    ):
        super().__init__()
        if d_model % n_heads:
            raise ModelError(f"d_model={d_model} must be divisible by n_heads={n_heads}")
        self.d_model, self.n_heads, self.n_slots = d_model, n_heads, n_slots
        self.head_dim = d_model // n_heads
        self.gate_logit_normalizer = gate_logit_normalizer
        self.chunk_size = chunk_size
        self.q_proj = nn.Linear(d_model, d_model, bias=False)
        self.k_proj = nn.Linear(d_model, d_model, bias=False)
        self.v_proj = nn.Linear(d_model, d_model, bias=False)
        self.conv = ShortConv(3 * d_model, short_conv) if short_conv else None
        self.backend = "auto"  # the chunk kernel (ops.gsa.BACKENDS); runtime.gsa_backend sets it
        self.f_proj = nn.Linear(d_model, n_heads * n_slots, bias=False)
        self.gate_bias = None  # [H * M], see init_long_memory
        self.norm = nn.RMSNorm(self.head_dim, eps=1e-5)
        self.o_proj = nn.Linear(d_model, d_model, bias=False)

    def _inputs(self, x: torch.Tensor, conv_state=None) -> tuple[tuple[torch.Tensor, ...], ...]:
        """x [B, T, D] (or [B, D] for one step) -> ((q, k [.., H, K]; v [.., H, V];
        s, g [.., H, M]), the short convolution's new state or None)."""
        heads = (*x.shape[:-1], self.n_heads, -1)
        q, k, v = self.q_proj(x), self.k_proj(x), self.v_proj(x)
        if self.conv is not None:  # the conv ends in SiLU, the swish feature map
            conv = self.conv if x.dim() == 3 else self.conv.step
            qkv, conv_state = conv(torch.cat([q, k, v], -1), conv_state)
            q, k, v = qkv.chunk(3, -1)
        else:
            q, k, v = F.silu(q), F.silu(k), F.silu(v)  # swish feature map
        f = self.f_proj(x) if self.gate_bias is None else self.f_proj(x) + self.gate_bias
        g = F.logsigmoid(f.view(heads)) / self.gate_logit_normalizer
        s = -torch.expm1(g)  # 1 - exp(g) without cancellation for g near 0
        return (q.view(heads), k.view(heads), v.view(heads), s, g), conv_state

    def init_half_lives(self, shortest: float, longest: float) -> None:
        """A learned forget-gate bias per slot that starts each head's M slots at half-lives
        spread log-uniformly from ``shortest`` to ``longest`` steps: alpha^h = 1/2 with
        alpha = exp(logsigmoid(b) / tau), so b = logit(2^(-tau / h)). The chrono-style
        generalisation of ``init_long_memory`` (a fixed bias on whole heads)."""
        if not 1 < shortest <= longest:
            raise ModelError(f"gate half-lives must satisfy 1 < shortest <= longest, got "
                             f"{shortest}, {longest}")
        h = torch.logspace(torch.log10(torch.tensor(float(shortest))),
                           torch.log10(torch.tensor(float(longest))), self.n_slots)
        b = torch.logit(torch.exp2(-self.gate_logit_normalizer / h).double()).float()
        self.gate_bias = nn.Parameter(b.repeat(self.n_heads))

    def init_long_memory(self, n_heads: int, bias: float) -> None:
        """Give the first ``n_heads`` heads a learned forget-gate bias starting at ``bias``:
        alpha = exp(logsigmoid(bias) / tau) starts close to 1 (bias 6, tau 8: half-life
        ~2,300 steps), so that these heads begin as long memories instead of the optimiser
        having to open them (the others start at logsigmoid(0) / 8: half-life ~8 steps)."""
        b = torch.zeros(self.n_heads, self.n_slots)
        b[:n_heads] = bias
        self.gate_bias = nn.Parameter(b.flatten())

    def _output(self, o: torch.Tensor) -> torch.Tensor:
        """o [..., H, V] -> [..., D]."""
        return self.o_proj(self.norm(o).flatten(-2))

    def init_state(self, batch_size: int, device=None, dtype=torch.float32):
        """Zero state: (hk [B, H, K, M], hv [B, H, M, V]), with the short convolution's last
        K-1 inputs [B, K-1, 3D] as a third entry when it is on."""
        H, K, M = self.n_heads, self.head_dim, self.n_slots
        state = (torch.zeros(batch_size, H, K, M, device=device, dtype=dtype),
                 torch.zeros(batch_size, H, M, K, device=device, dtype=dtype))
        if self.conv is not None:
            state += (self.conv.init_state(batch_size, device, dtype),)
        return state

    def _split(self, state):
        """state -> (the GSA memory (hk, hv) or None, the conv state or None)."""
        if state is None:
            return None, None
        return tuple(state[:2]), (state[2] if self.conv is not None else None)

    def _join(self, memory: State, conv_state):
        return tuple(memory) if self.conv is None else (*memory, conv_state)

    def forward(
        self, x: torch.Tensor, state: State | None = None, mode: str = "chunk"
    ) -> tuple[torch.Tensor, State]:
        """x [B, T, D], state from a previous segment or None -> (y [B, T, D], final state)."""
        if mode not in _MODES:
            raise ModelError(f"unknown mode {mode!r}; valid modes: {', '.join(_MODES)}")
        memory, conv_state = self._split(state)
        (q, k, v, s, g), conv_state = self._inputs(x, conv_state)
        if mode == "chunk":
            # backend "auto": fla's Triton kernel on CUDA when installed, else ours
            o, memory = gsa_chunkwise(q, k, v, s, g, initial_state=memory,
                                      output_final_state=True, chunk_size=self.chunk_size,
                                      backend=self.backend)
        else:
            o, memory = gsa_naive(q, k, v, s, g, initial_state=memory, output_final_state=True)
        return self._output(o), self._join(memory, conv_state)

    def step(self, x: torch.Tensor, state: State | None) -> tuple[torch.Tensor, State]:
        """One token: x [B, D] -> (y [B, D], new state); state None means zeros."""
        memory, conv_state = self._split(state)
        inputs, conv_state = self._inputs(x, conv_state)
        o, memory = gsa_step(*inputs, memory)
        return self._output(o), self._join(memory, conv_state)
