"""Throughput of the GSA SequenceModel on this machine: chunk-wise vs naive training, recurrent
inference. ``l2world bench gsa`` prints the dict that ``bench_gsa`` returns."""

from __future__ import annotations

import os
import platform
import resource
import time

import torch

from l2world.config import ConfigError
from l2world.models.sequence import SequenceConfig, SequenceModel


def _best_seconds(fn, repeats: int) -> float:
    """Fastest of `repeats` timed calls after one warm-up call (allocator, thread pool)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def _max_rss_mb() -> float:
    """Peak resident memory of this process so far (Linux reports KiB, macOS bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (2**20 if platform.system() == "Darwin" else 2**10)


def bench_gsa(
    batch_size: int = 32,
    seq_len: int = 200,
    d_model: int = 128,
    n_layers: int = 4,
    n_heads: int = 4,
    n_slots: int = 64,
    repeats: int = 3,
    threads: int | None = None,
    chunk_size: int = 16,
    include_naive: bool = True,
    naive_max_tokens: int = 6400,
) -> dict:
    """Training tokens/s (forward + backward of a mean-square loss) in chunk and naive mode, and
    recurrent ``step`` tokens/s (no grad), for a float32 model on CPU.

    max_rss_mb_after_* is the process-wide peak so far, so it is cumulative in the order
    step, chunk, naive: a later phase shows its own peak only if it exceeds the earlier ones.
    include_naive=False skips the naive reference, whose autograd graph grows to several GB
    (about 4.4 GB at the defaults, proportional to batch_size * seq_len); so does a batch of
    more than naive_max_tokens tokens, with the reason in ``naive_skipped``.
    """
    for key, value in (("batch_size", batch_size), ("seq_len", seq_len), ("d_model", d_model),
                       ("n_layers", n_layers), ("n_heads", n_heads), ("n_slots", n_slots),
                       ("repeats", repeats), ("chunk_size", chunk_size)):
        if value < 1:
            raise ConfigError(f"bench gsa: {key} must be >= 1, got {value}")
    if d_model % n_heads:
        raise ConfigError(f"bench gsa: d_model={d_model} is not divisible by heads={n_heads}")
    tokens = batch_size * seq_len
    naive_skipped = None
    if include_naive and tokens > naive_max_tokens:
        include_naive = False
        naive_skipped = (f"batch of {tokens} tokens > naive_max_tokens {naive_max_tokens}: the "
                         "naive reference's autograd graph grows with the tokens (4.4 GB at the "
                         "paper size, 32 x 200)")
    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        cfg = SequenceConfig(d_model=d_model, n_layers=n_layers, n_heads=n_heads, n_slots=n_slots,
                             chunk_size=chunk_size)
        torch.manual_seed(0)
        model = SequenceModel(cfg)
        x = torch.randn(batch_size, seq_len, d_model)
        result = {
            "settings": {"batch_size": batch_size, "seq_len": seq_len, "d_model": d_model,
                         "n_layers": n_layers, "n_heads": n_heads, "n_slots": n_slots,
                         "chunk_size": chunk_size, "repeats": repeats, "dtype": "float32"},
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "cpu": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
        }
        if naive_skipped:
            result["naive_skipped"] = naive_skipped

        def run_steps():
            with torch.no_grad():
                state = None
                for t in range(seq_len):
                    _, state = model.step(x[:, t], state)

        step_s = _best_seconds(run_steps, repeats)
        result["step_tokens_per_s"] = tokens / step_s
        result["max_rss_mb_after_step"] = _max_rss_mb()

        for mode in ("chunk", "naive") if include_naive else ("chunk",):
            def train_step(mode=mode):
                model.zero_grad(set_to_none=True)
                y, _ = model(x, mode=mode)
                y.square().mean().backward()

            seconds = _best_seconds(train_step, repeats)
            result[f"train_{mode}_tokens_per_s"] = tokens / seconds
            result[f"train_{mode}_seconds_per_batch"] = seconds
            result[f"max_rss_mb_after_{mode}"] = _max_rss_mb()
        if include_naive:
            result["train_speedup_chunk_over_naive"] = (
                result["train_chunk_tokens_per_s"] / result["train_naive_tokens_per_s"])
        return result
    finally:
        torch.set_num_threads(previous_threads)


def bench_gsa_from_args(args) -> dict:
    """``l2world bench gsa``: the size flags and --seq-len that are set override the defaults."""
    from l2world.bench.args import SIZE_FLAGS, set_flags
    return bench_gsa(**set_flags(args, {**SIZE_FLAGS, "seq_len": "seq_len"}))
