"""``l2world bench gsa``: training throughput (forward + backward) of the GSA op against the
core's matmul roofline and causal softmax attention, all measured side by side in one process.

Variants, on the same q, k, v [B, T, H, K] and gate logits f [B, T, H, M] (g = logsigmoid(f) / 8
and s = 1 - exp(g) as in the layer; loss mean(o^2)):

    chunk          our chunk form (``gsa_chunk``: factorised path where the decay allows)
    chunk-exact    our chunk form with exact pair weights (``chunk_exact.py``; the previous form)
    chunk-compiled ``torch.compile`` of ``gsa_chunk`` (only with compile=True; minutes to build)
    naive          our reference ``gsa_naive`` (Python loop over T)
    fla-naive      fla's ``naive_recurrent_gsa`` (when fla is installed; a loop over T)
    fla            fla's Triton ``chunk_gsa`` (CUDA with fla installed; else skipped)
    sdpa           causal ``scaled_dot_product_attention`` of the same heads [B, H, T, K]

FLOPs per token (fp32, backward counted as twice the forward):
    GSA  3 * H * 5 (K + V) M      the recurrent form: per head and token the two state updates
                                  h * alpha + outer product (3 per entry of hk [K, M] and
                                  hv [M, V]) and the two reads (2 per entry); gates and softmax
                                  over M left out. 245,760 at D=128, H=4, M=64.
    SDPA 3 * H * (K + V) (T + 1)  q k^T and A v over the (T + 1) / 2 keys a token sees on average.
Roofline: the faster of two fp32 ``torch.mm`` (512 x 512 x 512; the [B*T, D] x [D, D] projection
of the same tokens), timed in every repeat beside the variants on the same threads.
``device``: where every tensor lives; on CUDA each timed call is bracketed by synchronisations.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from l2world.config import ConfigError

VARIANTS = ("chunk", "chunk-exact", "naive", "fla-naive", "fla", "sdpa")
NAIVE = ("naive", "fla-naive")


@dataclass(frozen=True)
class GSABenchConfig:
    d_model: int = 128  # D = H * K
    n_heads: int = 4  # H
    n_slots: int = 64  # M, slots per head
    chunk_size: int = 16  # C of the chunk forms (the layer's default)
    seq_lens: tuple[int, ...] = (1000, 4000, 16000)  # T list
    tokens_per_batch: int = 16000  # B = max(1, tokens_per_batch // T)
    naive_tokens: int = 2000  # B of the naive forms = max(1, naive_tokens // T): loops over T
    naive_max_len: int = 1000  # naive forms only at T <= this (~10 s per call at 2,000 tokens)
    threads: tuple[int, ...] = (1,)  # torch thread counts, measured side by side
    repeats: int = 3  # timed samples per (variant, T, threads); medians are reported
    variants: tuple[str, ...] = VARIANTS
    compile: bool = False  # also "chunk-compiled" (torch.compile of gsa_chunk)
    device: str = "cpu"  # torch device of the inputs and the roofline matmuls

    def __post_init__(self):
        for key in ("d_model", "n_heads", "n_slots", "chunk_size", "tokens_per_batch",
                    "naive_tokens", "repeats"):
            if getattr(self, key) < 1:
                raise ConfigError(f"bench gsa: {key} must be >= 1, got {getattr(self, key)}")
        if self.d_model % self.n_heads:
            raise ConfigError(f"bench gsa: d_model={self.d_model} is not divisible by "
                              f"heads={self.n_heads}")
        for key in ("seq_lens", "threads"):
            if not getattr(self, key) or min(getattr(self, key)) < 1:
                raise ConfigError(f"bench gsa: {key} must be a non-empty list of values >= 1, "
                                  f"got {list(getattr(self, key))}")
        try:
            torch.device(self.device)
        except RuntimeError:
            raise ConfigError(f"bench gsa: device {self.device!r} is not a torch device") from None
        unknown = set(self.variants) - set(VARIANTS)
        if unknown:
            raise ConfigError(f"bench gsa: unknown variants {sorted(unknown)}; valid: "
                              f"{', '.join(VARIANTS)}")


def gsa_flops_per_token(H: int, K: int, V: int, M: int) -> int:
    return 3 * H * 5 * (K + V) * M


def sdpa_flops_per_token(H: int, K: int, V: int, T: int) -> float:
    return 3 * H * (K + V) * (T + 1)


def _op(name: str, cfg: GSABenchConfig):
    """name -> fn(q, k, v, f) returning the output to take the loss of, or None if unavailable."""
    from l2world.models.ops.gsa import gsa_chunk, gsa_naive
    from l2world.models.ops.gsa.chunk import gsa_chunk_path
    from l2world.models.ops.gsa.fla import fla_available, fla_naive_kernel, gsa_fla
    C = cfg.chunk_size
    if name == "sdpa":
        return lambda q, k, v, f: F.scaled_dot_product_attention(
            *(x.transpose(1, 2) for x in (q, k, v)), is_causal=True)
    gsa = {"chunk": lambda *a: gsa_chunk(*a, chunk_size=C),
           "chunk-exact": lambda *a: gsa_chunk_path(*a, chunk_size=C, path="exact"),
           "chunk-compiled": lambda *a: _compiled()(*a, chunk_size=C),
           "naive": gsa_naive}
    if name == "fla-naive":
        kernel = fla_naive_kernel()
        if kernel is None:
            return None
        gsa["fla-naive"] = lambda *a: gsa_fla(*a, kernel=kernel)
    if name == "fla":
        if not fla_available(cfg.device):
            return None
        gsa["fla"] = gsa_fla

    def run(q, k, v, f):
        g = F.logsigmoid(f) / 8
        return gsa[name](q, k, v, -torch.expm1(g), g)[0]
    return run


_COMPILED = []


def _compiled():
    if not _COMPILED:
        from l2world.models.ops.gsa import gsa_chunk
        _COMPILED.append(torch.compile(gsa_chunk, dynamic=False))
    return _COMPILED[0]


def _train_call(op, B: int, T: int, cfg: GSABenchConfig):
    """A closure running forward + backward of `op` on fixed random leaves [B, T, ...]."""
    H, M = cfg.n_heads, cfg.n_slots
    K = cfg.d_model // H
    gen = torch.Generator().manual_seed(T)
    leaves = [torch.randn(B, T, H, X, generator=gen).to(cfg.device).requires_grad_()
              for X in (K, K, K, M)]

    def call():
        for x in leaves:
            x.grad = None
        op(*leaves).square().mean().backward()
    return call


def _roofline_calls(cfg: GSABenchConfig) -> dict:
    """name -> (closure, FLOPs per call) of the fp32 matmuls the variants are compared to."""
    gen = torch.Generator().manual_seed(0)
    D, n = cfg.d_model, cfg.tokens_per_batch
    shapes = {"mm 512x512x512": (512, 512, 512), f"mm {n}x{D}x{D}": (n, D, D)}
    calls = {}
    for name, (a, b, c) in shapes.items():
        x, y = (torch.randn(*shape, generator=gen).to(cfg.device) for shape in ((a, b), (b, c)))
        calls[name] = ((lambda x=x, y=y: torch.mm(x, y)), 2 * a * b * c)
    return calls


def _seconds(fn) -> float:
    """Wall time of fn(); CUDA work queued before or by it is waited for (no-op on a CPU)."""
    sync = torch.cuda.synchronize if torch.cuda.is_initialized() else (lambda: None)
    sync()
    start = time.perf_counter()
    fn()
    sync()
    return time.perf_counter() - start


def _rows_at(T: int, cfg: GSABenchConfig, roofs: dict) -> list[dict]:
    """Measured rows of every variant at T, per thread count (order rotated per repeat)."""
    H, M = cfg.n_heads, cfg.n_slots
    K = cfg.d_model // H
    names = list(cfg.variants) + (["chunk-compiled"] if cfg.compile else [])
    rows, calls = [], {}
    for name in names:
        B = max(1, (cfg.naive_tokens if name in NAIVE else cfg.tokens_per_batch) // T)
        op = _op(name, cfg)
        if op is None:
            rows.append({"T": T, "variant": name, "skipped": (
                "needs a CUDA device and fla's Triton kernel" if name == "fla" else
                "fla is not installed") + " (pip install '.[fla]')"})
        elif name in NAIVE and T > cfg.naive_max_len:
            rows.append({"T": T, "variant": name, "skipped": f"T > naive_max_len "
                         f"{cfg.naive_max_len} (a Python loop over T)"})
        else:
            calls[name] = (B, _train_call(op, B, T, cfg))
    warm = {name: _seconds(fn) for name, (_, fn) in calls.items()}  # allocator, compile
    keys = list(calls) + list(roofs)
    samples = {(key, th): [] for key in keys for th in cfg.threads}
    for r in range(cfg.repeats):
        for th in cfg.threads:
            torch.set_num_threads(th)
            for key in keys[r % len(keys):] + keys[:r % len(keys)]:
                fn = calls[key][1] if key in calls else roofs[key][0]
                samples[key, th].append(_seconds(fn))
    for th in cfg.threads:
        roof = max(roofs[key][1] / statistics.median(samples[key, th]) for key in roofs)
        rows.append({"T": T, "variant": "roofline", "threads": th, "gflop_per_s": roof / 1e9,
                     "mm": {key: roofs[key][1] / statistics.median(samples[key, th]) / 1e9
                            for key in roofs}})
        for name, (B, _) in calls.items():
            secs = samples[name, th]
            med = statistics.median(secs)
            per_token = (sdpa_flops_per_token(H, K, K, T) if name == "sdpa"
                         else gsa_flops_per_token(H, K, K, M))
            flops = per_token * B * T / med
            rows.append({"T": T, "batch_size": B, "variant": name, "threads": th,
                         "seconds": med, "seconds_all": secs, "tokens_per_s": B * T / med,
                         "flops_per_token": per_token, "gflop_per_s": flops / 1e9,
                         "roofline_fraction": flops / roof, "warmup_s": warm[name]})
    return rows


def _goals(rows: list[dict]) -> list[dict]:
    """Issue 19's targets, one thread: chunk >= 40 % of the roofline at T = 1,000, and chunk
    tokens/s over SDPA's >= 1, 2, 6 at T = 1,000, 4,000, 16,000."""
    speed = {(r["T"], r["variant"]): r for r in rows if r.get("threads") == 1 and "skipped" not in r}
    out = []
    if (1000, "chunk") in speed:
        value = speed[1000, "chunk"]["roofline_fraction"]
        out.append({"goal": "chunk roofline_fraction at T=1000 >= 0.4", "value": value,
                    "met": value >= 0.4})
    for T, target in ((1000, 1), (4000, 2), (16000, 6)):
        if (T, "chunk") in speed and (T, "sdpa") in speed:
            value = speed[T, "chunk"]["tokens_per_s"] / speed[T, "sdpa"]["tokens_per_s"]
            out.append({"goal": f"chunk/sdpa tokens_per_s at T={T} >= {target}", "value": value,
                        "met": value >= target})
    return out


def bench_gsa(cfg: GSABenchConfig | None = None) -> dict:
    """The JSON of ``l2world bench gsa``: settings, FLOP counts, rows, goals, load average."""
    cfg = cfg or GSABenchConfig()
    H, M = cfg.n_heads, cfg.n_slots
    K = cfg.d_model // H
    previous = torch.get_num_threads()
    load = os.getloadavg()[0]  # the machine is shared: the 1-minute load before and after
    try:
        roofs = _roofline_calls(cfg)
        rows = [row for T in sorted(set(cfg.seq_lens)) for row in _rows_at(T, cfg, roofs)]
    finally:
        torch.set_num_threads(previous)
    return {"settings": dataclasses.asdict(cfg), "dtype": "float32",
            "flops_per_token": {"gsa": gsa_flops_per_token(H, K, K, M),
                                "gsa_formula": "3 * H * 5 * (K + V) * M",
                                "sdpa_formula": "3 * H * (K + V) * (T + 1)"},
            "rows": rows, "goals": _goals(rows), "load_average": [load, os.getloadavg()[0]]}


def bench_gsa_from_args(args) -> dict:
    """``l2world bench gsa``: the flags of ``bench.args`` that are set override the defaults."""
    from l2world.bench.args import set_flags
    fields = set_flags(args, {"d_model": "d_model", "heads": "n_heads", "slots": "n_slots",
                              "chunk_size": "chunk_size", "repeats": "repeats",
                              "seq_lens": "seq_lens", "tokens_per_batch": "tokens_per_batch",
                              "threads": "threads", "variants": "variants",
                              "device": "device"})
    if getattr(args, "seq_len", None) is not None:
        fields["seq_lens"] = (args.seq_len,)
    if getattr(args, "compile_gsa", False):
        fields["compile"] = True
    return bench_gsa(GSABenchConfig(**fields))
