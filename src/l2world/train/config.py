"""Run config in sections (data, model, optim, runtime) and the named presets of each family.

``l2world train --preset NAME [NAME ...] --set key=value``: presets stack (later ones win); a key
is ``section.field`` or a bare field name that exactly one section has. The model section is the
registered model's own ``Config`` (``models.base``), so its keys depend on ``--model``. Every
value is validated when the config is built; a bad one is a ``ConfigError`` naming the key.
Runtime keys (``RUNTIME_KEYS``) do not change what a run computes and may differ on resume.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields

from l2world.config import ConfigError, _coerce, _split


def _check(section: str, cfg, rules: dict) -> None:
    for key, (ok, what) in rules.items():
        if not ok(getattr(cfg, key)):
            raise ConfigError(f"{section}.{key} must be {what}, got {getattr(cfg, key)!r}")


_POS = (lambda v: v >= 1, ">= 1")
_NONNEG = (lambda v: v >= 0, ">= 0")


@dataclass(frozen=True)
class DataConfig:
    seq_len: int = 0  # training window in steps; 0 means the whole trajectory
    segment_len: int = 0  # block recurrence: segment length with the state carried; 0 = off
    loader_workers: int = 0  # data-loading worker processes (0: in the training process)
    prefetch: int = 2  # batches prepared ahead per worker

    def __post_init__(self):
        _check("data", self, {"seq_len": _NONNEG, "segment_len": _NONNEG,
                              "loader_workers": _NONNEG, "prefetch": _POS})
        if self.seq_len == 1 or self.segment_len == 1:
            raise ConfigError("data.seq_len and data.segment_len must be 0 or >= 2 "
                              "(a window of one step has no target)")


@dataclass(frozen=True)
class OptimConfig:
    batch_size: int = 128  # trajectories per step
    epochs: float = 100.0  # passes over the training set (used when max_steps == 0)
    max_steps: int = 0  # optimizer steps; 0 means derive from epochs
    lr: float = 1e-4  # peak learning rate (paper: 1e-4)
    lr_final: float = 2.04e-5  # learning rate at the end of the cosine decay (paper: 2.04e-5)
    warmup_steps: int = 1000  # linear warm-up from 0
    weight_decay: float = 0.01  # AdamW (PyTorch default)
    grad_clip: float = 1.0  # max global gradient norm
    seed: int = 0  # model initialisation, batch order and windows
    init_from: str = ""  # start from this run's (or checkpoint's) weights, frozen VAE excluded

    def __post_init__(self):
        _check("optim", self, {
            "batch_size": _POS, "max_steps": _NONNEG, "warmup_steps": _NONNEG,
            "epochs": (lambda v: v > 0, "> 0"), "lr": (lambda v: v > 0, "> 0"),
            "lr_final": _NONNEG, "weight_decay": _NONNEG, "grad_clip": (lambda v: v > 0, "> 0")})


@dataclass(frozen=True)
class RuntimeConfig:
    device: str = "auto"  # "auto" (CUDA when available, else CPU), "cpu", "cuda", "cuda:N"
    threads: int = 0  # torch intra-op threads; 0 leaves torch's default
    compile: bool = False  # torch.compile the model (measured: docs/benchmarks.md)
    chunk_size: int = 16  # GSA chunk length of the training form (speed and memory only)
    autocast: str = "auto"  # "auto": bf16 autocast on CUDA, none on CPU; "bf16"; "off"
    log_every: int = 25  # steps between metric rows (JSONL, TensorBoard)
    ckpt_every: int = 200  # steps between checkpoints (also saved at the end and on SIGINT/TERM)
    keep_every: int = 0  # also keep a snapshot every N steps (early-stage checkpoints); 0 = off
    gsa_backend: str = "auto"  # GSA chunk kernel: auto (fla on CUDA when installed), ours, fla

    def __post_init__(self):
        _check("runtime", self, {"threads": _NONNEG, "chunk_size": _POS, "log_every": _POS,
                                 "ckpt_every": _POS, "keep_every": _NONNEG,
                                 "autocast": (lambda v: v in ("auto", "bf16", "off"),
                                              "auto, bf16 or off"),
                                 "gsa_backend": (lambda v: v in ("auto", "ours", "fla"),
                                                 "auto, ours or fla")})


SECTIONS = {"data": DataConfig, "optim": OptimConfig, "runtime": RuntimeConfig}
# Keys that may change when a run resumes: they change speed, not what is computed.
RUNTIME_KEYS = tuple(f"runtime.{f.name}" for f in fields(RuntimeConfig)
                     if f.name not in ("log_every", "ckpt_every", "keep_every")) + (
    "data.loader_workers", "data.prefetch")


@dataclass(frozen=True)
class RunConfig:
    model_name: str
    model: object  # the registered model's Config
    data: DataConfig
    optim: OptimConfig
    runtime: RuntimeConfig

    def to_dict(self) -> dict:
        return {"model_name": self.model_name, **{s: dataclasses.asdict(getattr(self, s))
                                                  for s in ("model", *SECTIONS)}}


def build_run_config(model_name: str, presets=(), overrides=()) -> RunConfig:
    """The run config of ``model_name`` from stacked ``presets`` then ``overrides``
    (``key=value`` strings or a dict)."""
    from l2world.models.base import get_model
    classes = {"model": get_model(model_name).Config, **SECTIONS}
    owners: dict[str, list[str]] = {}
    for sec, cls in classes.items():
        for f in fields(cls):
            owners.setdefault(f.name, []).append(sec)
    values: dict[str, dict] = {s: {} for s in classes}

    def put(key: str, value, where: str):
        sec, _, name = key.rpartition(".")
        if not sec:
            if key not in owners:
                valid = ", ".join(f"{s}.{f.name}" for s, c in classes.items() for f in fields(c))
                raise ConfigError(f"unknown key {key!r} ({where}) for model {model_name}; "
                                  f"valid: {valid}")
            if len(owners[key]) > 1:
                raise ConfigError(f"key {key!r} is ambiguous; write one of "
                                  f"{', '.join(f'{s}.{key}' for s in owners[key])}")
            sec, name = owners[key][0], key
        if sec not in classes or name not in {f.name for f in fields(classes[sec])}:
            raise ConfigError(f"unknown key {key!r} ({where}); sections: {', '.join(classes)}")
        values[sec][name] = _coerce(classes[sec], name, value)

    for name in presets:
        if name not in PRESETS:
            raise ConfigError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")
        for k, v in PRESETS[name].items():
            if k.split(".")[-1] in owners or k.startswith(("data.", "optim.", "runtime.")):
                put(k, v, f"preset {name}")
            # a preset may carry keys of another model family; they are skipped for this one
    items = overrides.items() if isinstance(overrides, dict) else map(_split, overrides)
    for k, v in items:
        put(k, v, "override")
    built = {s: cls(**values[s]) for s, cls in classes.items()}
    return RunConfig(model_name=model_name, **built)


def run_config_from_dict(d: dict) -> RunConfig:
    from l2world.models.base import get_model
    return RunConfig(model_name=d["model_name"],
                     model=get_model(d["model_name"]).Config(**d["model"]),
                     **{s: cls(**d[s]) for s, cls in SECTIONS.items()})


# Presets, one block per family. Keys are bare field names (see build_run_config).
CARTPOLE_PRESETS: dict[str, dict] = {
    # Paper scale (appendix: D=128, L=4, d=4, l_M=64; batch 128, 100 epochs, 1e-4 -> 2.04e-5).
    "cartpole": {},
    # This machine: a smaller model and a step budget that trains in a few minutes on 2 cores.
    "cpu": dict(d_model=64, n_layers=2, n_heads=4, n_slots=32, batch_size=32, max_steps=600,
                lr=2e-3, lr_final=1e-4, warmup_steps=100, log_every=25, ckpt_every=250),
    # Tests and smoke runs.
    "tiny": dict(d_model=16, n_layers=1, n_heads=2, n_slots=8, batch_size=4, max_steps=6,
                 warmup_steps=2, lr=1e-3, log_every=2, ckpt_every=3),
}

MAZE_PRESETS: dict[str, dict] = {
    # Paper scale (appendix B.2/B.3: D=1024, L=18, 32 heads, l_M=64; batch 10, lr 2e-4 -> 8.8e-5;
    # 10K-step trajectories in segments of block recurrence).
    "maze-paper": dict(d_model=1024, n_layers=18, n_heads=32, n_slots=64, batch_size=10,
                       epochs=10.0, lr=2e-4, lr_final=8.8e-5, warmup_steps=1000,
                       seq_len=0, segment_len=1000, chunk_size=64),
    # This machine: 2.1 s/step at 1 thread on a loaded 2-core CPU (docs/benchmarks.md, bench
    # stage2), so 1500 steps take ~50 min there; docs/results.md ran 220 of them and found no
    # in-context learning at that budget (the sizing goal of issue 8 is not met yet).
    "maze-cpu": dict(d_model=128, n_layers=3, n_heads=4, n_slots=64, batch_size=8,
                     max_steps=1500, lr=1e-3, lr_final=1e-4, warmup_steps=100, seq_len=0,
                     segment_len=250, log_every=25, ckpt_every=250),
    "maze-tiny": dict(d_model=16, n_layers=1, n_heads=2, n_slots=8, batch_size=2, max_steps=4,
                      warmup_steps=1, lr=1e-3, log_every=2, ckpt_every=2),
    # The top-down maze as raw cell colours (`generate maze --view topdown-raw`) with
    # `l2world-raw`: the CPU plan of `l2world demo maze` (docs/results.md, the top-down rung,
    # R1: ~3.8 s/step at 1 thread on this 2-core CPU, batch 16 x 1000 steps).
    "maze-raw-cpu": dict(d_model=128, n_layers=2, n_heads=4, n_slots=64, batch_size=16,
                         max_steps=800, lr=2e-3, lr_final=1e-4, warmup_steps=50, seq_len=0,
                         segment_len=250, log_every=25, ckpt_every=50),
}

# The baselines' sizes at each preset (their keys are their own, so the L2World models skip
# them): parameter counts within 1.5x of L2World's at the CPU presets (docs/baselines.md,
# ``l2world bench model``); the data and optimizer keys are shared, so every model sees the same
# training frames. Paper-scale presets keep the baselines' own defaults (DreamerV3 size50m,
# NWM CDiT-XL).
_BASELINE_TINY = dict(deter=32, hidden=16, stoch=4, classes=4, blocks=2, mlp_layers=1,
                      dit_width=16, dit_depth=1, dit_heads=2, dit_tokens=1, sample_steps=2,
                      ema_decay=0.5)
BASELINE_SIZES: dict[str, dict] = {
    "cpu": dict(deter=112, hidden=56, stoch=8, classes=8, blocks=4, mlp_layers=2,
                dit_width=36, dit_depth=2, dit_heads=4, dit_tokens=1, sample_steps=10,
                ema_decay=0.99),
    "tiny": _BASELINE_TINY,
    "cartpole": dict(dit_tokens=1),  # a cart-pole state is one token
    "maze-cpu": dict(deter=256, hidden=128, stoch=16, classes=16, blocks=4, mlp_layers=2,
                     dit_width=96, dit_depth=2, dit_heads=4, dit_tokens=8, sample_steps=10,
                     ema_decay=0.995),
    "maze-tiny": {**_BASELINE_TINY, "dit_tokens": 4},
    # a 5 x 5 top-down window is 75 values: 5 tokens of one window row each
    "maze-raw-cpu": dict(deter=256, hidden=128, stoch=16, classes=16, blocks=4, mlp_layers=2,
                         dit_width=96, dit_depth=2, dit_heads=4, dit_tokens=5, sample_steps=10,
                         ema_decay=0.995),
}
PRESETS: dict[str, dict] = {name: {**p, **BASELINE_SIZES.get(name, {})}
                            for name, p in {**CARTPOLE_PRESETS, **MAZE_PRESETS}.items()}
# The paper-scale preset each model trains with when no --preset is given.
DEFAULT_PRESET = {"l2world-raw": "cartpole", "l2world-image": "maze-paper",
                  "dreamer": "cartpole", "nwm": "cartpole", "transformer": "cartpole"}
