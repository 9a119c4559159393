"""Reference Gated Slot Attention: the literal two-pass recurrence (Zhang et al. 2024,
arXiv:2409.07146).

Shapes: q, k [B, T, H, K]; v [B, T, H, V]; s, g [B, T, H, M]; state (hk [B, H, K, M],
hv [B, H, M, V]). Slow and obviously correct; the fast paths are tested against it.
"""

from __future__ import annotations

import torch

State = tuple[torch.Tensor, torch.Tensor]


def check_inputs(q, k, v, s, g, initial_state=None) -> tuple[int, int, int, int, int, int]:
    """Validate the shared GSA contract and return (B, T, H, K, V, M)."""
    if q.dim() != 4 or q.shape != k.shape:
        raise ValueError(f"q and k must both be [B, T, H, K]; got {tuple(q.shape)}, "
                         f"{tuple(k.shape)}")
    B, T, H, K = q.shape
    if v.dim() != 4 or v.shape[:3] != (B, T, H):
        raise ValueError(f"v must be [B, T, H, V] with B, T, H = {(B, T, H)}; got {tuple(v.shape)}")
    if s.dim() != 4 or s.shape[:3] != (B, T, H) or g.shape != s.shape:
        raise ValueError(f"s and g must both be [B, T, H, M]; got {tuple(s.shape)}, "
                         f"{tuple(g.shape)}")
    V, M = v.shape[-1], s.shape[-1]
    if initial_state is not None:
        hk, hv = initial_state
        if hk.shape != (B, H, K, M) or hv.shape != (B, H, M, V):
            raise ValueError(
                f"initial_state must be (hk [B, H, K, M] = {(B, H, K, M)}, hv [B, H, M, V] = "
                f"{(B, H, M, V)}); got {tuple(hk.shape)}, {tuple(hv.shape)}"
            )
    return B, T, H, K, V, M


def accumulation_dtype(dtype: torch.dtype) -> torch.dtype:
    """fp32 for half/bfloat16/fp32 inputs, fp64 stays fp64 (the parity tests rely on it)."""
    return torch.promote_types(dtype, torch.float32)


def zero_state(B: int, H: int, K: int, V: int, M: int, device, dtype) -> State:
    return (torch.zeros(B, H, K, M, device=device, dtype=dtype),
            torch.zeros(B, H, M, V, device=device, dtype=dtype))


def gsa_naive(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    s: torch.Tensor,
    g: torch.Tensor,
    scale: float | None = None,
    initial_state: State | None = None,
    output_final_state: bool = False,
) -> tuple[torch.Tensor, State | None]:
    """Two token loops over t = 0..T-1, per head, with alpha_t = exp(g_t) [M]:

        pass 1:  hk = hk * alpha_t[None, :] + k_t s_t^T    ok_t = (scale q_t) @ hk   [M]
                 qv_t = softmax(ok_t) over the M slots
        pass 2:  hv = hv * alpha_t[:, None] + s_t v_t^T    o_t = qv_t @ hv           [V]

    Contract: g <= 0 and s in [0, 1]. This literal recurrence (and ``gsa_recurrent``) stays
    right for g > 0 and checks neither; ``gsa_chunk`` is exact only for g <= 0 and refuses
    g > 0. scale defaults to
    K**-0.5; initial_state None means zeros. Returns o [B, T, H, V] in q's dtype and, if asked,
    the final (hk, hv) in the accumulation dtype.
    """
    B, T, H, K, V, M = check_inputs(q, k, v, s, g, initial_state)
    out_dtype, acc = q.dtype, accumulation_dtype(q.dtype)
    scale = K**-0.5 if scale is None else scale
    q, k, v, s, g = (x.transpose(1, 2).to(acc) for x in (q, k, v, s, g))
    if initial_state is None:
        hk, hv = zero_state(B, H, K, V, M, q.device, acc)
    else:
        hk, hv = (x.to(acc) for x in initial_state)
    decay = g.exp()

    ok = []
    for t in range(T):
        hk = hk * decay[:, :, t, None, :] + k[:, :, t, :, None] * s[:, :, t, None, :]
        ok.append(torch.einsum("bhk,bhkm->bhm", q[:, :, t] * scale, hk))
    qv = torch.stack(ok, dim=2).softmax(dim=-1)

    o = []
    for t in range(T):
        hv = hv * decay[:, :, t, :, None] + s[:, :, t, :, None] * v[:, :, t, None, :]
        o.append(torch.einsum("bhm,bhmv->bhv", qv[:, :, t], hv))
    o = torch.stack(o, dim=1).to(out_dtype)
    return o, ((hk, hv) if output_final_state else None)
