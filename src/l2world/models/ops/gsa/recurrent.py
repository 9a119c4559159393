"""Recurrent Gated Slot Attention: one token at a time, constant memory, for inference.

Per head: hk [K, M] and hv [M, V] are the slot keys and slot values; a step decays every slot by
exp(g_t), writes k_t (and v_t) into slot m with strength s_t[m], and reads with softmax over slots.
"""

from __future__ import annotations

import torch

from l2world.models.ops.gsa.naive import State, accumulation_dtype, check_inputs, zero_state


def gsa_step(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    s: torch.Tensor,
    g: torch.Tensor,
    state: State | None,
    scale: float | None = None,
) -> tuple[torch.Tensor, State]:
    """q, k [B, H, K]; v [B, H, V]; s, g [B, H, M]; state (hk [B, H, K, M], hv [B, H, M, V]) or
    None for zeros. Returns o [B, H, V] in q's dtype and the new state in the accumulation dtype.
    """
    B, _, H, K, V, M = check_inputs(*(x.unsqueeze(1) for x in (q, k, v, s, g)), state)
    out_dtype, acc = q.dtype, accumulation_dtype(q.dtype)
    scale = K**-0.5 if scale is None else scale
    q, k, v, s, g = (x.to(acc) for x in (q, k, v, s, g))
    if state is None:
        hk, hv = zero_state(B, H, K, V, M, q.device, acc)
    else:
        hk, hv = (x.to(acc) for x in state)
    decay = g.exp()
    hk = hk * decay.unsqueeze(-2) + k.unsqueeze(-1) * s.unsqueeze(-2)
    qv = ((q * scale).unsqueeze(-2) @ hk).softmax(dim=-1)  # [B, H, 1, M]
    hv = hv * decay.unsqueeze(-1) + s.unsqueeze(-1) * v.unsqueeze(-2)
    o = (qv @ hv).squeeze(-2)
    return o.to(out_dtype), (hk, hv)


def gsa_recurrent(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    s: torch.Tensor,
    g: torch.Tensor,
    scale: float | None = None,
    initial_state: State | None = None,
    output_final_state: bool = False,
) -> tuple[torch.Tensor, State | None]:
    """Same contract as ``gsa_naive``, computed by T calls of ``gsa_step``."""
    check_inputs(q, k, v, s, g, initial_state)
    state, o = initial_state, []
    for t in range(q.shape[1]):
        o_t, state = gsa_step(q[:, t], k[:, t], v[:, t], s[:, t], g[:, t], state, scale)
        o.append(o_t)
    return torch.stack(o, dim=1), (state if output_final_state else None)
