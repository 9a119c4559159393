"""What both chunk-wise GSA paths share: the chunk layout of the inputs, the within-chunk gate
cumsum, and the scan over chunk states (``chunk.py`` is the fast path, ``chunk_exact.py`` the
pair-weight path it falls back on)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from l2world.models.ops.gsa.naive import State, accumulation_dtype, check_inputs, zero_state


def to_chunks(x: torch.Tensor, pad: int, C: int, dtype: torch.dtype) -> torch.Tensor:
    """[B, T, H, X] -> [B, H, N, C, X], zero-padded at the end of time."""
    B, T, H, X = x.shape
    x = F.pad(x.to(dtype), (0, 0, 0, 0, 0, pad))
    return x.view(B, (T + pad) // C, C, H, X).permute(0, 3, 1, 2, 4).contiguous()


@dataclass
class Chunked:
    """The op's inputs in chunks: q (already scaled), k [B, H, N, C, K]; v [.., C, V];
    s, b [.., C, M] with b = within-chunk cumsum of g (<= 0); the initial state; and what is
    needed to undo the layout (T, out_dtype)."""

    q: torch.Tensor
    k: torch.Tensor
    v: torch.Tensor
    s: torch.Tensor
    b: torch.Tensor
    hk0: torch.Tensor
    hv0: torch.Tensor
    T: int
    out_dtype: torch.dtype

    def output(self, o: torch.Tensor) -> torch.Tensor:
        """o [B, H, N, C, V] -> [B, T, H, V] in the inputs' dtype."""
        B, H, N, C, V = o.shape
        return o.permute(0, 2, 3, 1, 4).reshape(B, N * C, H, V)[:, :self.T].to(self.out_dtype)


def chunk_inputs(q, k, v, s, g, scale, initial_state: State | None, C: int) -> Chunked:
    """Validate (``check_inputs``), pad T to a multiple of C with g = 0 and s = k = v = 0 (no
    decay, no write: outputs of real tokens and the final state stay unchanged), lay out."""
    B, T, H, K, V, M = check_inputs(q, k, v, s, g, initial_state)
    out_dtype, acc = q.dtype, accumulation_dtype(q.dtype)
    scale = K**-0.5 if scale is None else scale
    pad = (-T) % C
    q, k, v, s, g = (to_chunks(x, pad, C, acc) for x in (q, k, v, s, g))
    if initial_state is None:
        hk0, hv0 = zero_state(B, H, K, V, M, q.device, acc)
    else:
        hk0, hv0 = (x.to(acc) for x in initial_state)
    return Chunked(q * scale, k, v, s, g.cumsum(dim=3), hk0, hv0, T, out_dtype)


def scan_forward(h0, a, u) -> tuple[torch.Tensor, torch.Tensor]:
    """h_{n+1} = h_n * a_n + u_n over chunks -> (every h_n for n < N, h_N); shapes below."""
    starts = u.new_empty(u.shape)
    h = h0
    for n in range(u.shape[2]):
        starts[:, :, n] = h
        h = torch.addcmul(u[:, :, n], h, a[:, :, n])
    return starts, h


def scan_backward(a, starts, d_starts, d_final) -> tuple[torch.Tensor, ...]:
    """Gradients (d_h0, d_a, d_u) of ``scan_forward`` by one reverse loop; None means zeros."""
    d_h = torch.zeros_like(starts[:, :, 0]) if d_final is None else d_final
    d_u, d_a = torch.empty_like(starts), torch.empty_like(a)
    for n in reversed(range(starts.shape[2])):
        d_u[:, :, n] = d_h
        d_a[:, :, n] = (d_h * starts[:, :, n]).sum_to_size(d_a[:, :, n].shape)
        a_n = a[:, :, n]
        d_h = d_h * a_n if d_starts is None else torch.addcmul(d_starts[:, :, n], d_h, a_n)
    return d_h, d_a, d_u


class ScanStates(torch.autograd.Function):
    """h_{n+1} = h_n * a_n + u_n over chunks; returns every h_n (n < N) and h_N.

    h0 [B, H, P, R]; a [B, H, N, P or 1, R or 1] (the slot decay, broadcast over the other state
    axis); u [B, H, N, P, R]. A Function rather than a Python loop under autograd so the states
    are stored once (autograd would keep each h_n twice: for the product and for the stack)
    and the backward is one reverse loop instead of N graph nodes.
    """

    @staticmethod
    def forward(ctx, h0, a, u):
        starts, h = scan_forward(h0, a, u)
        ctx.save_for_backward(a, starts)
        return starts, h

    @staticmethod
    def backward(ctx, d_starts, d_final):
        a, starts = ctx.saved_tensors
        return scan_backward(a, starts, d_starts, d_final)
