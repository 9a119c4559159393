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

The split is exact in real arithmetic but needs exp(-b_j) to stay finite. Both factors are
taken relative to a fixed point m below the chunk start, half the exponent range down (m = -44
in fp32, -354 in fp64): exp(b_t - m) and exp(m - b_j) s_j lie within exp(+-|m|) for a chunk
that decays by D = -b_end <= 2|m| (the state terms are rescaled by exp(m)). A fixed m keeps
every output independent of later tokens, bit for bit (a per-chunk m would not). The path is
used when every chunk decays by at most the exponent range of the accumulation dtype (88 in
fp32, 709 in fp64), otherwise the whole call takes the exact
pair-weight path (``chunk_exact.py``), which never forms exp(-b). Offsetting at the chunk start
instead (exp(b_t) and exp(-b_j)) allowed only D <= 44 in fp32, and trained models passed that:
the maze demo's model reached D = 47-68 after 1000 steps and every call fell back to the
exact path, 1.7x slower.
"""

from __future__ import annotations

import math

import torch

from l2world.models.ops.gsa.chunk_exact import exact_chunks
from l2world.models.ops.gsa.naive import State
from l2world.models.ops.gsa.scan import Chunked, chunk_inputs, scan_backward, scan_forward

PATHS = ("auto", "factorised", "exact")


def span_limit(dtype: torch.dtype) -> float:
    """Largest within-chunk decay -b_end the factorised path takes: log(max float), so that its
    factors exp(b - m) and exp(m - b), m = -log(max float) / 2, stay within half of it."""
    return math.log(torch.finfo(dtype).max)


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
        m = -0.5 * span_limit(b.dtype)  # the reference point: a constant, so causal
        me = math.exp(m)
        e = (b - m).exp_()  # reference -> t, within exp(+-|m|) for a decay D <= 2|m|
        r = torch.exp(m - b).mul_(s)  # write at j relative to the reference
        w = r * e[:, -1:]  # write at j as seen at the chunk end, <= s
        e_end = e[:, -1] * me  # [n, M], the chunk's decay exp(b_end)
        hk, hk_final = scan_forward(hk0, e_end.view(B, H, -1, 1, M),
                                    (k.mT @ w).view(B, H, -1, K, M))
        hv, hv_final = scan_forward(hv0, e_end.view(B, H, -1, M, 1),
                                    (w.mT @ v).view(B, H, -1, M, V))
        hk, hv = hk.view(n, K, M), hv.view(n, M, V)
        qk = (q @ k.mT).mul_(causal)
        z = torch.baddbmm((q @ hk).mul_(me), qk, r)  # pass 1 before the decay to t
        qv = (z * e).softmax(dim=-1)
        p = qv * e
        attn = (p @ r.mT).mul_(causal)
        o = torch.baddbmm((p * me) @ hv, attn, v)
        ctx.save_for_backward(q, k, v, e, r, w, hk, hv, qk, z, qv, attn)
        ctx.me = me
        ctx.state_shape = (B, H, K, M)
        return o, hk_final, hv_final

    @staticmethod
    def _backward(ctx, d_o, d_hk_final, d_hv_final):
        q, k, v, e, r, w, hk, hv, qk, z, qv, attn = ctx.saved_tensors
        me = ctx.me
        n, C, M = e.shape
        causal = torch.ones(C, C, dtype=e.dtype, device=e.device).tril_()
        d_o = torch.zeros_like(v) if d_o is None else d_o.contiguous()
        p = qv * e
        # pass 2: o = (p * me) @ hv + attn @ v, attn = tril(p @ r^T)
        d_attn = (d_o @ v.mT).mul_(causal)
        d_p = torch.baddbmm((d_o @ hv.mT).mul_(me), d_attn, r)
        d_hv = (p * me).mT @ d_o
        d_v = attn.mT @ d_o
        d_r = d_attn.mT @ p
        # softmax and the decays: p = qv * e, qv = softmax(z * e)
        d_e = d_p * qv
        d_ok = d_p.mul_(e)
        d_ok = qv * (d_ok - (d_ok * qv).sum(dim=-1, keepdim=True))
        d_e.addcmul_(d_ok, z)
        d_z = d_ok.mul_(e)
        # pass 1: z = (q @ hk) * me + qk @ r, qk = tril(q k^T)
        d_qk = (d_z @ r.mT).mul_(causal)
        d_r.baddbmm_(qk.mT, d_z)
        d_zs = d_z * me
        d_q = torch.baddbmm(d_zs @ hk.mT, d_qk, k)
        d_hk = q.mT @ d_zs
        d_k = d_qk.mT @ q
        # the scans over chunk states, and the writes w that feed them
        B, H, K, M = ctx.state_shape
        e_end = e[:, -1] * me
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
        d_r.addcmul_(d_w, e[:, -1:])  # w = r * e[:, -1]
        # e_end = e[:, -1] * me
        d_e[:, -1] += (d_w * r).sum(dim=1) + (d_ak.reshape(n, M) + d_av.reshape(n, M)) * me
        d_b = d_e.mul_(e).sub_(d_r * r)  # e = exp(b - m), r = exp(m - b) * s, m constant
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
