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
and a few elementwise passes over [.., C, M] tensors, which autograd differentiates.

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
from l2world.models.ops.gsa.scan import Chunked, ScanStates, chunk_inputs

PATHS = ("auto", "factorised", "exact")


def span_limit(dtype: torch.dtype) -> float:
    """Largest within-chunk decay -b_end the factorised path takes: half of log(max float)."""
    return 0.5 * math.log(torch.finfo(dtype).max)


def factorised_chunks(x: Chunked) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Chunked inputs -> (o [B, H, N, C, V], final hk, final hv), the matmul form above."""
    q, k, v, s, b = x.q, x.k, x.v, x.s, x.b
    C = b.shape[-2]
    causal = torch.ones(C, C, dtype=b.dtype, device=b.device).tril_()
    decay_in = b.exp()  # [B, H, N, C, M], chunk start -> t, <= 1
    s_rel = torch.exp(-b) * s  # write at j relative to the chunk start, >= s
    chunk_decay = decay_in[:, :, :, -1]  # [B, H, N, M]
    write_out = s_rel * chunk_decay.unsqueeze(3)  # write at j, as seen at the chunk end

    hk_writes = k.transpose(-1, -2) @ write_out  # [B, H, N, K, M]
    hk, hk_final = ScanStates.apply(x.hk0, chunk_decay.unsqueeze(-2), hk_writes)
    qk = (q @ k.transpose(-1, -2)) * causal  # [B, H, N, C, C]
    qv = ((qk @ s_rel + q @ hk) * decay_in).softmax(dim=-1)  # [B, H, N, C, M]
    p = qv * decay_in
    attn = (p @ s_rel.transpose(-1, -2)) * causal  # [B, H, N, C, C]

    hv_writes = write_out.transpose(-1, -2) @ v  # [B, H, N, M, V]
    hv, hv_final = ScanStates.apply(x.hv0, chunk_decay.unsqueeze(-1), hv_writes)
    o = p @ hv + attn @ v  # [B, H, N, C, V]
    return o, hk_final, hv_final


def check_gates(g: torch.Tensor) -> None:
    """ValueError unless every log forget gate g [B, T, H, M] is <= 0 (NaN is let through).

    Always on, as it is cheap: one max over g, 0.12-0.14 ms for g [32, 200, 4, 64], under 0.1 %
    of the 1.67 s training step of ``l2world bench gsa``'s default model (4 layers, one check
    each) on this project's 2-core Xeon, torch 2.13.0+cpu, 1 thread; measured with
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
