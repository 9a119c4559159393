"""Chunk-wise parallel Gated Slot Attention for training.

Both GSA passes are gated linear attentions over the same gates (pass 1: k -> s, gate on the
value side; pass 2: s -> v, gate on the key side), so inside a chunk of C tokens both weight a
pair j <= t by exp(b_t[m] - b_j[m]) s_j[m], b = within-chunk cumsum of g <= 0. Split at the
chunk start, exp(b_t - b_j) = exp(b_t) * exp(-b_j), the intra-chunk parts become matmuls
(per chunk and head, shapes [C, C] and [C, M]):

    ok = exp(b) * (tril(q k^T) @ (exp(-b) s)  +  q @ hk_n)         pass 1, [C, M]
    qv = softmax_m(ok);  p = qv * exp(b)
    o  = tril(p @ (exp(-b) s)^T) @ v  +  p @ hv_n                   pass 2, [C, V]

with hk_n, hv_n the states at the chunk start (``scan.ScanStates``). This is the form of fla's
GLA/GSA kernels at the sub-chunk level; on the CPU it keeps all the work in batched matmuls
and a few elementwise passes over [.., C, M] tensors, with the backward written out
(``_Factorised``).

The split is exact in real arithmetic but needs exp(-b_j) to stay finite: it is used when
every chunk's total decay -b_end is at most half the exponent range of the accumulation dtype
(44 in fp32, 354 in fp64; so exp(-b) and the products it enters stay far from overflow and
exp(b) from underflow), otherwise the whole call takes the exact pair-weight path
(``chunk_exact.py``), which never forms exp(-b). At the layer's gate scale (logsigmoid / 8)
a chunk of 64 tokens decays by 44 only if its gates average below -0.69 per token.
"""

from __future__ import annotations

import math

import torch

from l2world.models.ops.gsa.chunk_exact import exact_chunks
from l2world.models.ops.gsa.naive import State
from l2world.models.ops.gsa.scan import Chunked, chunk_inputs, scan_backward, scan_forward

PATHS = ("auto", "factorised", "exact")


def span_limit(dtype: torch.dtype) -> float:
    """Largest within-chunk decay -b_end the factorised path takes: half of log(max float)."""
    return 0.5 * math.log(torch.finfo(dtype).max)


class _Factorised(torch.autograd.Function):
    """The matmul form above for all chunks at once, with its backward written out.

    q, k [n, C, K]; v [n, C, V]; s, b [n, C, M] (n = B * H * N, chunk-major within (B, H));
    hk0 [B, H, K, M], hv0 [B, H, M, V] -> o [n, C, V], final hk, hv. Written out because under
    autograd most of the time went to elementwise passes over gradients that the matmuls'
    backward hands over transposed (strided loops) and to summing the gradients of tensors that
    enter several products; here every elementwise pass runs on contiguous tensors and the
    sums are fused into ``baddbmm``. Saves [.., C, M]-sized tensors only.
    """

    @staticmethod
    def forward(ctx, q, k, v, s, b, hk0, hv0):
        # the inputs are already in the accumulation dtype (fp32 under bf16 autocast); autocast
        # must not turn the products back into bf16 inside the written-out passes
        with torch.autocast(q.device.type, enabled=False):
            return _Factorised._forward(ctx, q, k, v, s, b, hk0, hv0)

    @staticmethod
    def backward(ctx, d_o, d_hk_final, d_hv_final):
        with torch.autocast(d_o.device.type, enabled=False):
            return _Factorised._backward(ctx, d_o, d_hk_final, d_hv_final)

    @staticmethod
    def _forward(ctx, q, k, v, s, b, hk0, hv0):
        B, H, K, M = hk0.shape
        n, C, V = v.shape
        causal = torch.ones(C, C, dtype=b.dtype, device=b.device).tril_()
        e = b.exp()  # chunk start -> t, <= 1
        r = torch.exp(-b).mul_(s)  # write at j relative to the chunk start, >= s
        e_end = e[:, -1]  # [n, M], the chunk's decay
        w = r * e_end.unsqueeze(1)  # write at j as seen at the chunk end, <= s
        hk, hk_final = scan_forward(hk0, e_end.view(B, H, -1, 1, M),
                                    (k.mT @ w).view(B, H, -1, K, M))
        hv, hv_final = scan_forward(hv0, e_end.view(B, H, -1, M, 1),
                                    (w.mT @ v).view(B, H, -1, M, V))
        hk, hv = hk.view(n, K, M), hv.view(n, M, V)
        qk = (q @ k.mT).mul_(causal)
        z = torch.baddbmm(q @ hk, qk, r)  # pass 1 before the decay to t
        qv = (z * e).softmax(dim=-1)
        p = qv * e
        attn = (p @ r.mT).mul_(causal)
        o = torch.baddbmm(p @ hv, attn, v)
        ctx.save_for_backward(q, k, v, e, r, w, hk, hv, qk, z, qv, attn)
        ctx.state_shape = (B, H, K, M)
        return o, hk_final, hv_final

    @staticmethod
    def _backward(ctx, d_o, d_hk_final, d_hv_final):
        q, k, v, e, r, w, hk, hv, qk, z, qv, attn = ctx.saved_tensors
        n, C, M = e.shape
        causal = torch.ones(C, C, dtype=e.dtype, device=e.device).tril_()
        d_o = torch.zeros_like(v) if d_o is None else d_o.contiguous()
        p = qv * e
        # pass 2: o = p @ hv + attn @ v, attn = tril(p @ r^T)
        d_attn = (d_o @ v.mT).mul_(causal)
        d_p = torch.baddbmm(d_o @ hv.mT, d_attn, r)
        d_hv = p.mT @ d_o
        d_v = attn.mT @ d_o
        d_r = d_attn.mT @ p
        # softmax and the decays: p = qv * e, qv = softmax(z * e)
        d_e = d_p * qv
        d_ok = d_p.mul_(e)
        d_ok = qv * (d_ok - (d_ok * qv).sum(dim=-1, keepdim=True))
        d_e.addcmul_(d_ok, z)
        d_z = d_ok.mul_(e)
        # pass 1: z = q @ hk + qk @ r, qk = tril(q k^T)
        d_qk = (d_z @ r.mT).mul_(causal)
        d_r.baddbmm_(qk.mT, d_z)
        d_q = torch.baddbmm(d_z @ hk.mT, d_qk, k)
        d_hk = q.mT @ d_z
        d_k = d_qk.mT @ q
        # the scans over chunk states, and the writes w that feed them
        B, H, K, M = ctx.state_shape
        e_end = e[:, -1]
        d_hk0, d_ak, d_hk_writes = scan_backward(
            e_end.view(B, H, -1, 1, M), hk.view(B, H, -1, K, M), d_hk.view(B, H, -1, K, M),
            d_hk_final)
        d_hv0, d_av, d_hv_writes = scan_backward(
            e_end.view(B, H, -1, M, 1), hv.view(B, H, -1, M, hv.shape[-1]),
            d_hv.view(B, H, -1, M, hv.shape[-1]), d_hv_final)
        d_hk_writes, d_hv_writes = d_hk_writes.view(n, K, M), d_hv_writes.view(n, M, -1)
        d_k.baddbmm_(w, d_hk_writes.mT)  # hk_writes = k^T @ w
        d_v.baddbmm_(w, d_hv_writes)  # hv_writes = w^T @ v
        d_w = torch.baddbmm(k @ d_hk_writes, v, d_hv_writes.mT)
        d_r.addcmul_(d_w, e_end.unsqueeze(1))  # w = r * e_end
        d_e[:, -1] += (d_w * r).sum(dim=1) + d_ak.reshape(n, M) + d_av.reshape(n, M)
        d_b = d_e.mul_(e).sub_(d_r * r)  # e = exp(b), r = exp(-b) * s
        d_s = d_r.div_(e)
        return d_q, d_k, d_v, d_s, d_b, d_hk0, d_hv0


def factorised_chunks(x: Chunked) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Chunked inputs -> (o [B, H, N, C, V], final hk, final hv), the matmul form above."""
    B, H, N, C, V = x.v.shape
    flat = (y.reshape(-1, C, y.shape[-1]) for y in (x.q, x.k, x.v, x.s, x.b))
    o, hk, hv = _Factorised.apply(*flat, x.hk0, x.hv0)
    return o.view(B, H, N, C, V), hk, hv


def check_gates(g: torch.Tensor) -> None:
    """ValueError unless every log forget gate g [B, T, H, M] is <= 0 (NaN is let through).

    Always on, as it is cheap: one max over g, 0.12-0.14 ms for g [32, 200, 4, 64], under 0.1 %
    of the 1.67 s training step of the paper-size GSA sequence model (4 layers, one check
    each, batch 32 x 200) on this project's 2-core Xeon, torch 2.13.0+cpu, 1 thread; measured with
    ``python -m timeit -s "import torch; from l2world.models.ops.gsa.chunk import check_gates;
    torch.set_num_threads(1); g = -torch.rand(32, 200, 4, 64)" "check_gates(g)"``.
    Skipped while torch.compile traces, where a data-dependent branch would break the graph.
    """
    if torch.compiler.is_compiling() or g.numel() == 0:
        return
    top = g.detach().amax()
    if top > 0:
        raise ValueError(f"g: gsa_chunk needs log forget gates g <= 0 (decay exp(g) <= 1); got "
                         f"max g = {top.item():.4g}. gsa_naive and gsa_recurrent compute g > 0 "
                         "literally")


def pick_path(x: Chunked, path: str = "auto") -> str:
    """"factorised" when every chunk's decay fits ``span_limit`` (or when asked), else "exact"."""
    if path not in PATHS:
        raise ValueError(f"path must be one of {PATHS}, got {path!r}")
    if path != "auto":
        return path
    if torch.compiler.is_compiling() or x.b.numel() == 0:
        return "factorised"
    worst = -x.b[:, :, :, -1].detach().amin()
    return "exact" if worst > span_limit(x.b.dtype) else "factorised"


def gsa_chunk_path(q, k, v, s, g, scale=None, initial_state=None, output_final_state=False,
                   chunk_size: int = 16, path: str = "auto"):
    """``gsa_chunk`` with the path chosen by the caller: "auto" (as gsa_chunk), "factorised"
    (for tests of the fast path; inexact where a chunk decays past ``span_limit``) or "exact"
    (the pair-weight form, the bench's reference)."""
    check_gates(g)
    x = chunk_inputs(q, k, v, s, g, scale, initial_state, chunk_size)
    run = factorised_chunks if pick_path(x, path) == "factorised" else exact_chunks
    o, hk, hv = run(x)
    return x.output(o), ((hk, hv) if output_final_state else None)


def gsa_chunk(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    s: torch.Tensor,
    g: torch.Tensor,
    scale: float | None = None,
    initial_state: State | None = None,
    output_final_state: bool = False,
    chunk_size: int = 16,
) -> tuple[torch.Tensor, State | None]:
    """Same contract as ``gsa_naive``; any T >= 1 (padded internally to a multiple of C).

    Refuses g > 0 (``check_gates``): both paths rely on exp(b_t - b_j) <= 1 for j <= t.
    """
    return gsa_chunk_path(q, k, v, s, g, scale, initial_state, output_final_state, chunk_size)
