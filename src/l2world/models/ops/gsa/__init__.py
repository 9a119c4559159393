"""Gated Slot Attention (Zhang et al. 2024): naive reference, chunk-wise training path and
recurrent inference path, all with one contract (see ``naive.gsa_naive``).

``gsa_chunkwise`` picks the chunk-wise implementation: "ours" (``chunk.gsa_chunk``, any
device), "fla" (fla's Triton ``chunk_gsa``, CUDA only, optional extra ``fla``) or "auto"
(fla on a CUDA device when it is importable, else ours).
"""

from l2world.errors import L2WorldError
from l2world.models.ops.gsa.chunk import gsa_chunk
from l2world.models.ops.gsa.fla import fla_available, gsa_fla
from l2world.models.ops.gsa.naive import gsa_naive
from l2world.models.ops.gsa.recurrent import gsa_recurrent, gsa_step

BACKENDS = ("auto", "ours", "fla")


class GSABackendError(L2WorldError):
    """An unknown GSA backend, or "fla" asked for where it cannot run."""


def resolve_backend(backend: str, device) -> str:
    """"auto" | "ours" | "fla" -> the implementation that runs on `device` ("ours" or "fla")."""
    if backend not in BACKENDS:
        raise GSABackendError(f"unknown GSA backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if backend == "auto":
        return "fla" if fla_available(device) else "ours"
    if backend == "fla" and not fla_available(device):
        raise GSABackendError(f"GSA backend 'fla' needs a CUDA device and fla's chunk_gsa "
                              f"(pip install '.[fla]'); got device {device}")
    return backend


def gsa_chunkwise(q, k, v, s, g, scale=None, initial_state=None, output_final_state=False,
                  chunk_size: int = 16, backend: str = "auto"):
    """The chunk-wise training form on the chosen backend; contract of ``gsa_naive``."""
    run = gsa_fla if resolve_backend(backend, q.device) == "fla" else gsa_chunk
    return run(q, k, v, s, g, scale=scale, initial_state=initial_state,
               output_final_state=output_final_state, chunk_size=chunk_size)


__all__ = ["BACKENDS", "GSABackendError", "gsa_chunk", "gsa_chunkwise", "gsa_fla", "gsa_naive",
           "gsa_recurrent", "gsa_step", "resolve_backend"]
