"""``l2world bench model``: GSA training and inference speed against references and baselines.

Training (one ``GatedSlotAttention`` layer, forward + backward of a mean-square loss, fp32, batch
B = max(1, tokens_per_batch // T)): our chunk-wise form, our naive reference, fla's
``naive_recurrent_gsa`` (when fla is installed) on the same layer's projections, and a causal
softmax-attention layer of the same width and heads (torch SDPA).

Inference (stacks of L layers, batch 1): ms per ``step`` after a context of P tokens, for the
GSA ``SequenceModel`` and a KV-cache transformer of the same width and depth; bytes of the
recurrent state and of the KV cache; and, in a fresh process per (model, P), the peak RSS while
decoding, after the prefill's memory was handed back and the peak counter reset.

World models (``bench/world_models.py``): parameters, training frames/s and inference ms/step of
L2World, ``dreamer`` and ``nwm`` at the CPU presets, side by side.

``device``: where the training and inference benches run (the layer's "chunk" mode takes fla's
Triton kernel on CUDA when fla is installed: ``chunk_backend`` in the JSON says which); peak RSS
and the world-model rows are CPU measurements and are skipped on another device.

Timings alternate variants, thread counts and positions within each repeat, so that load from
other jobs on a shared machine spreads over all of them; the JSON keeps every sample and
reports medians. A (variant, T) pair whose time per call, projected from the smaller T, exceeds
``max_seconds`` is skipped with the reason in the JSON.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import dataclasses
import gc
import math
import multiprocessing
import os
import statistics
from dataclasses import dataclass

import torch

from l2world.bench.args import SIZE_FLAGS, set_flags
from l2world.bench.baselines import CausalAttention, KVTransformer, cache_bytes
from l2world.bench.gsa import _seconds  # wall time, CUDA synchronised
from l2world.bench.world_models import bench_world_models
from l2world.config import ConfigError
from l2world.models.gsa import GatedSlotAttention
from l2world.models.ops.gsa import resolve_backend
from l2world.models.ops.gsa.fla import fla_naive_kernel, gsa_fla
from l2world.models.sequence import SequenceConfig, SequenceModel

TRAIN_VARIANTS = ("chunk", "naive", "fla-naive", "softmax")
MODELS = ("gsa", "kv-transformer")


@dataclass(frozen=True)
class ModelBenchConfig:
    d_model: int = 128  # D (paper cart-pole size)
    n_heads: int = 4  # H
    n_slots: int = 64  # M, GSA slots per head
    n_layers: int = 4  # L of the inference stacks (the training bench times one layer)
    chunk_size: int = 16  # C of our chunk-wise form
    seq_lens: tuple[int, ...] = (1000, 4000, 10000)  # training T list
    tokens_per_batch: int = 8192  # training batch B = max(1, tokens_per_batch // T)
    threads: tuple[int, ...] = (1, 2)  # torch thread counts, measured side by side
    repeats: int = 5  # timed samples per (variant, T, threads); the median is reported
    max_seconds: float = 30.0  # skip a (variant, T) projected to take longer per call
    positions: tuple[int, ...] = (100, 10000)  # inference context positions P
    decode_steps: int = 32  # steps per inference sample, from P on
    memory: bool = True  # peak RSS of decoding, one fresh process per (model, P)
    # L2World next to the baselines at these presets (bench/world_models.py); () = off
    world_models: tuple[str, ...] = ("cpu", "maze-cpu")
    device: str = "cpu"  # torch device of the training and inference benches

    def __post_init__(self):
        for key in ("d_model", "n_heads", "n_slots", "n_layers", "chunk_size",
                    "tokens_per_batch", "repeats", "decode_steps"):
            if getattr(self, key) < 1:
                raise ConfigError(f"bench model: {key} must be >= 1, got {getattr(self, key)}")
        if self.d_model % self.n_heads:
            raise ConfigError(f"bench model: d_model={self.d_model} is not divisible by "
                              f"heads={self.n_heads}")
        for key in ("seq_lens", "threads", "positions"):
            values = getattr(self, key)
            if not values or min(values) < 1:
                raise ConfigError(f"bench model: {key} must be a non-empty list of values >= 1, "
                                  f"got {list(values)}")
        try:
            torch.device(self.device)
        except RuntimeError:
            raise ConfigError(f"bench model: device {self.device!r} is not a torch "
                              "device") from None
        if self.max_seconds <= 0:
            raise ConfigError(f"bench model: max_seconds must be > 0, got {self.max_seconds}")


def _train_fns(cfg: ModelBenchConfig) -> dict:
    """variant -> callable(x [B, T, D]) running forward + backward; GSA variants share one layer
    (same weights, same projections), only the op differs."""
    torch.manual_seed(0)
    gsa = GatedSlotAttention(cfg.d_model, cfg.n_heads, cfg.n_slots,
                             chunk_size=cfg.chunk_size).to(cfg.device)
    attn = CausalAttention(cfg.d_model, cfg.n_heads).to(cfg.device)
    fla_naive = fla_naive_kernel()

    def fla_layer(x):
        o, _ = gsa_fla(*gsa._inputs(x)[0], kernel=fla_naive)  # _inputs: (q..g), conv state
        return gsa._output(o)

    forwards = {"chunk": lambda x: gsa(x, mode="chunk")[0],
                "naive": lambda x: gsa(x, mode="naive")[0],
                "softmax": lambda x: attn(x)[0]}
    if fla_naive is not None:
        forwards["fla-naive"] = fla_layer

    def train(forward, module):
        def run(x):
            module.zero_grad(set_to_none=True)
            forward(x).square().mean().backward()
        return run

    return {name: train(f, attn if name == "softmax" else gsa) for name, f in forwards.items()}


def _projected(history: list[tuple[int, int, float]], T: int, tokens: int):
    """(seconds, why) of one call at (T, tokens) from measured (T, tokens, seconds) points, or
    None. Time per token is taken to grow as T^p: p fitted to the last two points and clamped to
    [0, 2], or p = 1 (attention-like, the cautious guess) from one point."""
    if not history:
        return None
    t1, n1, s1 = history[-1]
    p = 1.0
    if len(history) > 1:
        t0, n0, s0 = history[-2]
        p = min(2.0, max(0.0, math.log((s1 / n1) / (s0 / n0)) / math.log(t1 / t0)))
    return (s1 / n1 * (T / t1) ** p * tokens,
            f"from {s1:.3g} s for {n1} tokens at T={t1}, assuming time per token ~ T^{p:.1f}")


def bench_train(cfg: ModelBenchConfig) -> tuple[list[dict], list[dict]]:
    """Rows (T, variant, threads, seconds, tokens_per_s | skipped) and ratio rows."""
    fns = _train_fns(cfg)
    rows, ratios = [], []
    history = {name: [] for name in TRAIN_VARIANTS}
    for name in TRAIN_VARIANTS:
        if name not in fns:
            rows.append({"T": None, "variant": name, "skipped": "fla is not installed "
                         "(pip install '.[fla]')"})
    for T in sorted(set(cfg.seq_lens)):
        B = max(1, cfg.tokens_per_batch // T)
        x = torch.randn(B, T, cfg.d_model, generator=torch.Generator().manual_seed(T)).to(
            cfg.device)
        active = []
        for name in (n for n in TRAIN_VARIANTS if n in fns):
            guess = _projected(history[name], T, B * T)
            if guess is not None and guess[0] > cfg.max_seconds:
                rows.append({"T": T, "batch_size": B, "variant": name, "skipped":
                             f"projected {guess[0]:.3g} s per call > max_seconds "
                             f"{cfg.max_seconds:g} ({guess[1]})"})
                continue
            torch.set_num_threads(max(cfg.threads))
            warm = _seconds(lambda: fns[name](x))  # allocator and thread pool warm-up
            history[name].append((T, B * T, warm))
            active.append(name)
        samples = {(n, th): [] for n in active for th in cfg.threads}
        for r in range(cfg.repeats if active else 0):
            for th in cfg.threads:
                torch.set_num_threads(th)
                for name in active[r % len(active):] + active[:r % len(active)]:
                    samples[name, th].append(_seconds(lambda: fns[name](x)))
        for (name, th), secs in samples.items():
            med = statistics.median(secs)
            rows.append({"T": T, "batch_size": B, "variant": name, "threads": th,
                         "seconds": med, "seconds_all": secs, "tokens_per_s": B * T / med})
        ratios += _ratios(rows, T, cfg.threads)
    return rows, ratios


def _ratios(rows: list[dict], T: int, threads) -> list[dict]:
    """chunk tokens/s over every other measured variant at T, per thread count."""
    out = []
    for th in threads:
        speed = {r["variant"]: r["tokens_per_s"] for r in rows
                 if r["T"] == T and r.get("threads") == th}
        for other in TRAIN_VARIANTS[1:]:
            if "chunk" in speed and other in speed:
                out.append({"T": T, "threads": th, "ratio": f"chunk/{other}",
                            "value": speed["chunk"] / speed[other]})
    return out


def _inference_model(cfg: ModelBenchConfig, kind: str):
    torch.manual_seed(0)
    if kind == "gsa":
        return SequenceModel(SequenceConfig(d_model=cfg.d_model, n_layers=cfg.n_layers,
                                            n_heads=cfg.n_heads, n_slots=cfg.n_slots,
                                            chunk_size=cfg.chunk_size)).to(cfg.device).eval()
    return KVTransformer(cfg.d_model, cfg.n_heads, cfg.n_layers).to(cfg.device).eval()


def _prefilled(cfg: ModelBenchConfig, kind: str, P: int):
    """(decode(n) running n steps from position P, bytes of the state or cache at P)."""
    model = _inference_model(cfg, kind)
    gen = torch.Generator().manual_seed(P)
    prefix = torch.randn(1, P, cfg.d_model, generator=gen).to(cfg.device)
    xs = torch.randn(cfg.decode_steps, 1, cfg.d_model, generator=gen).to(cfg.device)
    with torch.no_grad():
        if kind == "gsa":
            _, state = model(prefix)
            nbytes = sum(t.numel() * t.element_size() for s in state for t in s)
        else:
            _, cache = model.prefill(prefix, capacity=P + cfg.decode_steps)
            nbytes = cache_bytes(cache)

    @torch.no_grad()
    def decode(n: int):
        if kind == "gsa":
            s = state  # step returns new tensors, so every sample starts from position P
            for i in range(n):
                _, s = model.step(xs[i], s)
        else:
            for c in cache:
                c["len"] = P
            for i in range(n):
                model.step(xs[i], cache)

    return decode, nbytes


def bench_inference(cfg: ModelBenchConfig) -> list[dict]:
    """Rows (model, position, threads, ms_per_step, state_bytes), medians over repeats."""
    torch.set_num_threads(max(cfg.threads))
    runs = {(kind, P): _prefilled(cfg, kind, P) for kind in MODELS for P in cfg.positions}
    keys = list(runs)
    for decode, _ in runs.values():
        decode(cfg.decode_steps)  # warm-up
    samples = {(key, th): [] for key in keys for th in cfg.threads}
    for r in range(cfg.repeats):
        for th in cfg.threads:
            torch.set_num_threads(th)
            for key in keys[r % len(keys):] + keys[:r % len(keys)]:
                samples[key, th].append(
                    1e3 * _seconds(lambda: runs[key][0](cfg.decode_steps)) / cfg.decode_steps)
    return [{"model": kind, "position": P, "threads": th, "ms_per_step": statistics.median(ms),
             "ms_per_step_all": ms, "state_bytes": runs[kind, P][1]}
            for ((kind, P), th), ms in samples.items()]


def _proc_status_kb(key: str) -> int | None:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return None


def decode_peak_rss(cfg_fields: dict, kind: str, P: int) -> dict:
    """In a fresh process: RSS before decoding and its peak while decoding (MiB), one thread.
    The prefill's buffers are freed and handed back (malloc_trim) and the peak reset
    (/proc/self/clear_refs) before the decode steps, so the peak is the decoding's own."""
    torch.set_num_threads(1)
    cfg = ModelBenchConfig(**cfg_fields)
    decode, nbytes = _prefilled(cfg, kind, P)
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return {"model": kind, "position": P, "skipped": "needs Linux /proc/self/clear_refs"}
    before = _proc_status_kb("VmRSS")
    decode(cfg.decode_steps)
    peak = _proc_status_kb("VmHWM")
    return {"model": kind, "position": P, "state_bytes": nbytes,
            "rss_before_decode_mib": before / 1024, "peak_rss_decode_mib": peak / 1024}


def bench_memory(cfg: ModelBenchConfig) -> list[dict]:
    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    ctx = multiprocessing.get_context("spawn")
    rows = []
    for kind in MODELS:
        for P in cfg.positions:
            with concurrent.futures.ProcessPoolExecutor(1, mp_context=ctx) as pool:
                rows.append(pool.submit(decode_peak_rss, fields, kind, P).result())
    return rows


def bench_model(cfg: ModelBenchConfig | None = None) -> dict:
    """The JSON of ``l2world bench model``: settings, train rows and ratios, inference rows,
    memory rows, and the two goals of issue 8 with the measured values."""
    cfg = cfg or ModelBenchConfig()
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # for the memory subprocesses
    previous = torch.get_num_threads()
    try:
        train, ratios = bench_train(cfg)
        infer = bench_inference(cfg)
    finally:
        torch.set_num_threads(previous)
    on_cpu = torch.device(cfg.device).type == "cpu"
    memory = bench_memory(cfg) if cfg.memory and on_cpu else []
    world = (bench_world_models(cfg.world_models, min(cfg.repeats, 3))
             if cfg.world_models and on_cpu else [])
    return {"settings": dataclasses.asdict(cfg), "dtype": "float32",
            "chunk_backend": resolve_backend("auto", cfg.device),
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
            "fla": _fla_version(), "train": train, "train_ratios": ratios,
            "inference": infer, "inference_ratios": _position_ratios(infer, cfg),
            "memory": memory, "world_models": world}


def _position_ratios(rows: list[dict], cfg: ModelBenchConfig) -> list[dict]:
    """ms/step at the largest position over ms/step at the smallest, per model and threads
    (goal for GSA: <= 1.1)."""
    lo, hi = min(cfg.positions), max(cfg.positions)
    ms = {(r["model"], r["position"], r["threads"]): r["ms_per_step"] for r in rows}
    return [{"model": kind, "threads": th, "ratio": f"ms_per_step@{hi}/ms_per_step@{lo}",
             "value": ms[kind, hi, th] / ms[kind, lo, th]}
            for kind in MODELS for th in cfg.threads if lo != hi]


def _fla_version():
    try:
        from importlib.metadata import version
        return version("fla-core")
    except Exception:
        return None


def bench_model_from_args(args) -> dict:
    """``l2world bench model``: the flags of ``bench.args`` that are set override the defaults."""
    fields = set_flags(args, {**SIZE_FLAGS, **{k: k for k in (
        "seq_lens", "tokens_per_batch", "threads", "max_seconds", "positions", "decode_steps",
        "device", "world_models")}})
    if getattr(args, "no_memory", False):
        fields["memory"] = False
    if getattr(args, "no_world_models", False):
        fields["world_models"] = ()
    return bench_model(ModelBenchConfig(**fields))
