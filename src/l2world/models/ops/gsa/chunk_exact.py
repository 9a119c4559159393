"""Chunk-wise GSA with exact pair weights: the fallback of ``chunk.py`` for chunks whose gates
decay too much to factorise, and this project's first chunk form (kept as the reference of
``l2world bench gsa``, variant "chunk-exact").

Both GSA passes are gated linear attentions over the same gates: pass 1 maps k -> s with the
gate on the value side (slots M), pass 2 maps s -> v with the gate on the key side (slots M).
Inside a chunk of C tokens both therefore need the same weights

    W[t, j, m] = exp(b_t[m] - b_j[m]) * s_j[m]   for j <= t,   b = within-chunk cumsum of g,

built per chunk as [C, C, M]. Every exponent is <= 0, so very negative gates underflow to 0
instead of overflowing (no exp(-b_j) / exp(b_t) factorisation). Chunks are joined by a loop
over chunk states, with writes weighted by exp(b_C - b_j) and states decayed by exp(b_C).

W is B * H * T * C * M numbers, far more than anything else here. Under plain autograd it and
its exp would be stored for every layer (~2.5 GB per layer at B=32, T=1000, C=8, M=64) and
most of the time would go to allocating them, so ``_SlotRead`` rebuilds W in cache-sized
blocks, once in forward and once in backward, and stores only [.., C, M]-sized tensors.
"""

from __future__ import annotations

import torch

from l2world.models.ops.gsa.scan import Chunked, ScanStates

# exp(-60) ~ 1e-26: far below the fp32 resolution of every sum a pair weight enters
_EXP_FLOOR = -60.0


def _pair_weights(b: torch.Tensor, s: torch.Tensor, keep_e: bool) -> tuple[torch.Tensor, ...]:
    """b, s [..., C, M] -> (E, W) [..., C(t), C(j), M]: E = exp(b_t - b_j) masked to j <= t,
    W = E * s_j. Without keep_e, W overwrites E (one buffer of this size instead of two)."""
    C = b.shape[-2]
    causal = torch.ones(C, C, dtype=b.dtype, device=b.device).tril_().unsqueeze(-1)
    # paper: exp(b_t - b_j) exactly; here the exponent is clamped to [-60, 0] and the future
    # zeroed after exp, because exp of -inf or of an underflowing argument takes a slow path
    # on x86 (10-100x). Past exponents are <= 0 anyway (g <= 0), so the upper clamp only
    # touches future entries, which the mask then zeroes.
    e = (b.unsqueeze(-2) - b.unsqueeze(-3)).clamp_(_EXP_FLOOR, 0.0).exp_().mul_(causal)
    return e, (e * s.unsqueeze(-3) if keep_e else e.mul_(s.unsqueeze(-3)))


def _pair_grads(p, e, s) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradients w.r.t. (b, s) from p = dL/dW [..., C, C, M] (overwritten) and E; -> [..., C, M]."""
    p = p.mul_(e)  # dL/dW * dW/ds_j
    ds = p.sum(dim=-3)
    p = p.mul_(s.unsqueeze(-3))  # dL/d(b_t - b_j)
    return p.sum(dim=-2) - p.sum(dim=-3), ds


def _contract_j(a: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """sum_j a[t, j] W[t, j, m]: a [n, C, C], W [n, C, C, M] -> [n, C, M]."""
    return (a.unsqueeze(-2) @ w).squeeze(-2)


def _contract_m(w: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """sum_m W[t, j, m] c[t, m]: W [n, C, C, M], c [n, C, M] -> [n, C, C]."""
    return (w @ c.unsqueeze(-1)).squeeze(-1)


def _row_blocks(n: int, row_numel: int) -> list[slice]:
    """Slices of chunk rows whose W (row_numel numbers per row) fits in about 1 MiB of fp32:
    W then stays in cache between its few elementwise passes, and freed blocks are reused by
    the allocator instead of being page-faulted in afresh (the main cost at full size)."""
    rows = max(1, _BLOCK_NUMEL // row_numel)
    return [slice(i, min(i + rows, n)) for i in range(0, n, rows)]


_BLOCK_NUMEL = 1 << 18


class _SlotRead(torch.autograd.Function):
    """The intra-chunk part of both passes, with the softmax that joins them:

        qv[t] = softmax_m(ok_inter[t, m] + sum_j qk[t, j] W[t, j, m])     [..., C, M]
        A[t, j] = sum_m qv[t, m] W[t, j, m]                               [..., C, C]

    qk [..., C, C]; ok_inter, b, s [..., C, M]. One Function for both passes so that W is
    built once per block in forward and once in backward, and never stored.
    """

    @staticmethod
    def forward(ctx, qk, ok_inter, b, s):
        C, M = b.shape[-2:]
        qkf, okf, bf, sf = (y.reshape(-1, *y.shape[-2:]) for y in (qk, ok_inter, b, s))
        qv, attn = torch.empty_like(okf), torch.empty_like(qkf)
        for i in _row_blocks(bf.shape[0], C * C * M):
            w = _pair_weights(bf[i], sf[i], keep_e=False)[1]
            qv[i] = (okf[i] + _contract_j(qkf[i], w)).softmax(dim=-1)
            attn[i] = _contract_m(w, qv[i])
        qv, attn = qv.view_as(ok_inter), attn.view_as(qk)
        ctx.save_for_backward(qk, qv, b, s)
        return qv, attn

    @staticmethod
    def backward(ctx, d_qv, d_attn):
        qk, qv, b, s = ctx.saved_tensors
        C, M = b.shape[-2:]
        d_qv = torch.zeros_like(qv) if d_qv is None else d_qv
        d_attn = torch.zeros_like(qk) if d_attn is None else d_attn
        flat = (y.reshape(-1, *y.shape[-2:]) for y in (qk, qv, b, s, d_qv, d_attn))
        qkf, qvf, bf, sf, dqvf, daf = flat
        d_qk, d_ok, d_b, d_s = (torch.empty_like(y) for y in (qkf, qvf, bf, sf))
        for i in _row_blocks(bf.shape[0], C * C * M):
            e, w = _pair_weights(bf[i], sf[i], keep_e=True)
            dq = dqvf[i] + _contract_j(daf[i], w)
            d_ok[i] = qvf[i] * (dq - (dq * qvf[i]).sum(dim=-1, keepdim=True))  # softmax backward
            d_qk[i] = _contract_m(w, d_ok[i])
            # dL/dW = qk[t, j] d_ok[t, m] + d_attn[t, j] qv[t, m], written into W's buffer
            p = torch.mul(qkf[i].unsqueeze(-1), d_ok[i].unsqueeze(-2), out=w)
            p.addcmul_(daf[i].unsqueeze(-1), qvf[i].unsqueeze(-2))
            d_b[i], d_s[i] = _pair_grads(p, e, sf[i])
        return d_qk.view_as(qk), d_ok.view_as(qv), d_b.view_as(b), d_s.view_as(s)


def exact_chunks(x: Chunked) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Chunked inputs -> (o [B, H, N, C, V], final hk, final hv), pair weights built exactly."""
    q, k, v, s, b = x.q, x.k, x.v, x.s, x.b
    b_end = b[:, :, :, -1]  # [B, H, N, M]
    decay_in = b.exp()  # start of chunk -> token t
    write_out = (b_end.unsqueeze(3) - b).exp() * s  # write at j, as seen at the chunk end
    chunk_decay = b_end.exp()

    hk_writes = k.transpose(-1, -2) @ write_out  # [B, H, N, K, M]
    hk, hk_final = ScanStates.apply(x.hk0, chunk_decay.unsqueeze(-2), hk_writes)
    qk = q @ k.transpose(-1, -2)  # [B, H, N, C, C]
    qv, attn = _SlotRead.apply(qk, (q @ hk) * decay_in, b, s)  # [B, H, N, C, M], [.., C, C]

    hv_writes = write_out.transpose(-1, -2) @ v  # [B, H, N, M, V]
    hv, hv_final = ScanStates.apply(x.hv0, chunk_decay.unsqueeze(-1), hv_writes)
    o = (qv * decay_in) @ hv + attn @ v  # [B, H, N, C, V]
    return o, hk_final, hv_final
