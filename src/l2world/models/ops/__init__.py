"""Sequence-mixing operators: pure tensor functions, no parameters."""

from l2world.models.ops.gsa import gsa_chunk, gsa_naive, gsa_recurrent, gsa_step

__all__ = ["gsa_chunk", "gsa_naive", "gsa_recurrent", "gsa_step"]
