"""fla's Triton chunk-wise GSA kernel (``fla.ops.gsa.chunk_gsa``, optional extra ``fla``) behind
our op's contract, for CUDA; and fla's pure-torch reference ``naive_recurrent_gsa`` for the
parity test and ``l2world bench model`` on any device.

Layout (fla-core 0.6.1, read from its source): q, k [B, T, H, K]; v [B, T, H, V]; s, g
[B, T, H, M]; state (hk [B, H, K, M], hv [B, H, M, V]) with ``state_v_first=False``: the same
as ours, so the conversion is contiguity, dtypes and, for older fla versions whose ops still
take ``head_first`` (then [B, H, T, ...] by default), asking for the time-second layout.

``fla.ops`` imports triton at import time, and triton is not on a CPU-only torch install; the
reference file imports only torch and einops, so it is loaded from its path when ``fla.ops``
cannot be imported. Untested on a GPU so far (no device was available): see docs/benchmarks.md.
"""

from __future__ import annotations

import functools
import importlib.util
import inspect
from pathlib import Path

import torch

from l2world.models.ops.gsa.naive import State, accumulation_dtype, check_inputs


@functools.lru_cache(maxsize=None)
def fla_chunk_kernel():
    """fla's ``chunk_gsa``, or None when fla or triton is not importable."""
    try:
        from fla.ops.gsa import chunk_gsa
    except ImportError:
        return None
    return chunk_gsa


@functools.lru_cache(maxsize=None)
def fla_naive_kernel():
    """fla's ``naive_recurrent_gsa``, or None when fla (or einops) is not installed."""
    try:
        from fla.ops.gsa.naive import naive_recurrent_gsa
        return naive_recurrent_gsa
    except ImportError:
        pass
    spec = importlib.util.find_spec("fla")
    if spec is None or importlib.util.find_spec("einops") is None:
        return None
    path = Path(next(iter(spec.submodule_search_locations))) / "ops" / "gsa" / "naive.py"
    if not path.is_file():
        return None
    module_spec = importlib.util.spec_from_file_location("_l2world_fla_gsa_naive", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module.naive_recurrent_gsa


def fla_available(device: torch.device | str) -> bool:
    """True where the "auto" backend picks fla: a CUDA device and an importable ``chunk_gsa``."""
    return torch.device(device).type == "cuda" and fla_chunk_kernel() is not None


def gsa_fla(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    s: torch.Tensor,
    g: torch.Tensor,
    scale: float | None = None,
    initial_state: State | None = None,
    output_final_state: bool = False,
    chunk_size: int | None = None,
    kernel=None,
) -> tuple[torch.Tensor, State | None]:
    """Same contract as ``gsa_naive`` (o in q's dtype, final state in the accumulation dtype).

    kernel: fla's ``chunk_gsa`` by default; any function with its signature (the tests pass
    ``fla_naive_kernel()`` to check the conversion on a CPU). chunk_size is ignored: fla picks
    its own tile (64), and our C only tunes our CPU path.
    """
    B, T, H, K, V, M = check_inputs(q, k, v, s, g, initial_state)
    kernel = fla_chunk_kernel() if kernel is None else kernel
    if kernel is None:
        raise RuntimeError("gsa_fla needs fla's chunk_gsa: pip install '.[fla]' on a CUDA machine")
    out_dtype, acc = q.dtype, accumulation_dtype(q.dtype)
    q, k, v, s, g = (x.contiguous() for x in (q, k, v, s, g))
    if initial_state is not None:
        initial_state = tuple(x.to(acc).contiguous() for x in initial_state)
    kwargs = {}
    if "head_first" in inspect.signature(kernel).parameters:
        kwargs["head_first"] = False
    o, final = kernel(q, k, v, s, g, scale=scale, initial_state=initial_state,
                      output_final_state=output_final_state, **kwargs)
    if not output_final_state:
        return o.to(out_dtype), None
    hk, hv = final
    return o.to(out_dtype), (hk.to(acc), hv.to(acc))
