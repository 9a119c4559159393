"""Gated Slot Attention (Zhang et al. 2024): naive reference, chunk-wise training path and
recurrent inference path, all with one contract (see ``naive.gsa_naive``)."""

from l2world.models.ops.gsa.chunk import gsa_chunk
from l2world.models.ops.gsa.naive import gsa_naive
from l2world.models.ops.gsa.recurrent import gsa_recurrent, gsa_step

__all__ = ["gsa_chunk", "gsa_naive", "gsa_recurrent", "gsa_step"]
