"""Gated Slot Attention token mixer (Zhang et al. 2024, arXiv:2409.07146), after fla's
GatedSlotAttention layer (swish feature maps, per-head RMSNorm; no short convolution).

Each head keeps M slots, a bounded memory: per token every slot forgets by alpha_t = exp(g_t) and
takes the fresh (k_t, v_t) with strength s_t = 1 - alpha_t; a query reads the slots with a softmax
over their keys. ``forward`` runs a whole sequence (chunk-wise, or the naive reference);
``step`` runs one token with the same weights and constant memory.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from l2world.models.base import ModelError
from l2world.models.ops import gsa_naive, gsa_step
from l2world.models.ops.gsa import gsa_chunkwise
from l2world.models.ops.gsa.naive import State

_MODES = ("chunk", "naive")


class GatedSlotAttention(nn.Module):
    """x [B, T, D] -> y [B, T, D], with H heads of size K = V = D // H and M slots per head.

    gate_logit_normalizer tau: g = logsigmoid(W_f x) / tau keeps the forget gates close to 1
    (8 as in fla), so that slots remember over long spans from initialisation on.
    """

    def __init__(
        self,
        d_model: int,
        n_heads: int,
        n_slots: int,
        gate_logit_normalizer: float = 8.0,
        chunk_size: int = 16,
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
        self.f_proj = nn.Linear(d_model, n_heads * n_slots, bias=False)
        self.gate_bias = None  # [H * M], see init_long_memory
        self.norm = nn.RMSNorm(self.head_dim, eps=1e-5)
        self.o_proj = nn.Linear(d_model, d_model, bias=False)

    def _inputs(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """x [..., D] -> q, k [..., H, K]; v [..., H, V]; s, g [..., H, M]."""
        heads = (*x.shape[:-1], self.n_heads, -1)
        q = F.silu(self.q_proj(x)).view(heads)  # swish feature map
        k = F.silu(self.k_proj(x)).view(heads)
        v = F.silu(self.v_proj(x)).view(heads)
        f = self.f_proj(x) if self.gate_bias is None else self.f_proj(x) + self.gate_bias
        g = F.logsigmoid(f.view(heads)) / self.gate_logit_normalizer
        s = -torch.expm1(g)  # 1 - exp(g) without cancellation for g near 0
        return q, k, v, s, g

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

    def init_state(self, batch_size: int, device=None, dtype=torch.float32) -> State:
        """Zero state: (hk [B, H, K, M], hv [B, H, M, V])."""
        H, K, M = self.n_heads, self.head_dim, self.n_slots
        return (torch.zeros(batch_size, H, K, M, device=device, dtype=dtype),
                torch.zeros(batch_size, H, M, K, device=device, dtype=dtype))

    def forward(
        self, x: torch.Tensor, state: State | None = None, mode: str = "chunk"
    ) -> tuple[torch.Tensor, State]:
        """x [B, T, D], state from a previous segment or None -> (y [B, T, D], final state)."""
        if mode not in _MODES:
            raise ModelError(f"unknown mode {mode!r}; valid modes: {', '.join(_MODES)}")
        q, k, v, s, g = self._inputs(x)
        if mode == "chunk":
            # backend "auto": fla's Triton kernel on CUDA when installed, else ours
            o, state = gsa_chunkwise(q, k, v, s, g, initial_state=state, output_final_state=True,
                                     chunk_size=self.chunk_size)
        else:
            o, state = gsa_naive(q, k, v, s, g, initial_state=state, output_final_state=True)
        return self._output(o), state

    def step(self, x: torch.Tensor, state: State | None) -> tuple[torch.Tensor, State]:
        """One token: x [B, D] -> (y [B, D], new state); state None means zeros."""
        o, state = gsa_step(*self._inputs(x), state)
        return self._output(o), state
