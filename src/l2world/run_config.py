"""Run config in sections (data, model, optim, runtime) and the named presets of each family.

``l2world train --preset NAME [NAME ...] --set key=value``: presets stack (later ones win); a
preset sets the model's own sizes (``WorldModel.presets``) and the data, optim and runtime keys
below (``PRESETS``), each in its section. A ``--set`` key is ``section.field`` or a bare field
name that exactly one section has. The model section is the
registered model's own ``Config`` (``models.base``), so its keys depend on ``--model``. Every
value is validated when the config is built; a bad one is a ``ConfigError`` naming the key.
Runtime keys (``RUNTIME_KEYS``) do not change what a run computes and may differ on resume.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, fields

from l2world.config import ConfigError, build_sections


def _check(section: str, cfg, rules: dict) -> None:
    for key, (ok, what) in rules.items():
        if not ok(getattr(cfg, key)):
            raise ConfigError(f"{section}.{key} must be {what}, got {getattr(cfg, key)!r}")


_POS = (lambda v: v >= 1, ">= 1")
_NONNEG = (lambda v: v >= 0, ">= 0")


@dataclass(frozen=True, kw_only=True)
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


@dataclass(frozen=True, kw_only=True)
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


@dataclass(frozen=True, kw_only=True)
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


@dataclass(frozen=True, kw_only=True)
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
    (``key=value`` strings or a dict), built by ``config.build_sections``."""
    from l2world.models.base import get_model
    classes = {"model": get_model(model_name).Config, **SECTIONS}
    built = build_sections(classes, functools.partial(preset_sections, model_name), presets,
                           overrides, f"model {model_name}")
    return RunConfig(model_name=model_name, **built)


def run_config_from_dict(d: dict) -> RunConfig:
    from l2world.models.base import get_model
    return RunConfig(model_name=d["model_name"],
                     model=get_model(d["model_name"]).Config(**d["model"]),
                     **{s: cls(**d[s]) for s, cls in SECTIONS.items()})


# Presets of the data, optim and runtime sections, one block per family: {preset: {section:
# {field: value}}}. A model's sizes at each preset are its own (``WorldModel.presets`` in its
# file), so a model field never collides with another model's or with these keys.
CARTPOLE_PRESETS: dict[str, dict] = {
    # Paper scale (appendix: D=128, L=4, d=4, l_M=64; batch 128, 100 epochs, 1e-4 -> 2.04e-5).
    "cartpole": {},
    # This machine: a smaller model and a step budget that trains in a few minutes on 2 cores.
    "cpu": {"optim": dict(batch_size=32, max_steps=600, lr=2e-3, lr_final=1e-4, warmup_steps=100),
            "runtime": dict(log_every=25, ckpt_every=250)},
    # Tests and smoke runs.
    "tiny": {"optim": dict(batch_size=4, max_steps=6, warmup_steps=2, lr=1e-3),
             "runtime": dict(log_every=2, ckpt_every=3)},
}

MAZE_PRESETS: dict[str, dict] = {
    # Paper scale (appendix B.2/B.3: D=1024, L=18, 32 heads, l_M=64; batch 10, lr 2e-4 -> 8.8e-5;
    # 10K-step trajectories in segments of block recurrence).
    "maze-paper": {"optim": dict(batch_size=10, epochs=10.0, lr=2e-4, lr_final=8.8e-5,
                                 warmup_steps=1000),
                   "data": dict(seq_len=0, segment_len=1000), "runtime": dict(chunk_size=64)},
    # This machine: 2.1 s/step at 1 thread on a loaded 2-core CPU (docs/benchmarks.md, bench
    # stage2), so 1500 steps take ~50 min there; docs/results.md ran 220 of them and found no
    # in-context learning at that budget (the sizing goal of issue 8 is not met yet).
    "maze-cpu": {"optim": dict(batch_size=8, max_steps=1500, lr=1e-3, lr_final=1e-4,
                               warmup_steps=100),
                 "data": dict(seq_len=0, segment_len=250),
                 "runtime": dict(log_every=25, ckpt_every=250)},
    "maze-tiny": {"optim": dict(batch_size=2, max_steps=4, warmup_steps=1, lr=1e-3),
                  "runtime": dict(log_every=2, ckpt_every=2)},
    # The top-down maze as raw cell colours (`generate maze --view topdown-raw`) with
    # `l2world-raw`: the CPU plan of `l2world demo maze` (docs/results.md, the top-down rung,
    # R1: ~3.8 s/step at 1 thread on this 2-core CPU, batch 16 x 1000 steps).
    "maze-raw-cpu": {"optim": dict(batch_size=16, max_steps=800, lr=2e-3, lr_final=1e-4,
                                   warmup_steps=50),
                     "data": dict(seq_len=0, segment_len=250),
                     "runtime": dict(log_every=25, ckpt_every=50)},
}
PRESETS: dict[str, dict] = {**CARTPOLE_PRESETS, **MAZE_PRESETS}


def preset_names(model_name: str) -> list[str]:
    """The presets ``model_name`` has sizes for: the shared ones in ``PRESETS`` order, then its
    own."""
    from l2world.models.base import get_model
    own = get_model(model_name).presets
    return [p for p in PRESETS if p in own] + [p for p in own if p not in PRESETS]


def preset_sections(model_name: str, preset: str) -> dict[str, dict]:
    """{section: {field: value}} of ``preset`` for ``model_name``: the model's own sizes and the
    shared data, optim and runtime keys. A preset the model has no sizes for is refused."""
    from l2world.models.base import get_model
    model = get_model(model_name)
    if preset not in model.presets:
        raise ConfigError(f"model {model_name} has no sizes for preset {preset!r}; "
                          f"valid: {', '.join(preset_names(model_name))}")
    return {"model": model.presets[preset], **PRESETS.get(preset, {})}
