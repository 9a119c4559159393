"""The world-model protocol and the registry of world models by name.

Contract (the trainer and the evaluator use nothing else):

    model = get_model(name).build(config, spec, chunk_size)     # spec: data.spec.DataSpec
    state = model.init_state(B, device)                          # None or nested tensors
    loss, logs, state = model.loss(batch, state)                 # training segment, see below
    pred, state = model.step(x_t, state)                         # one step, constant memory
    errors = model.errors(pred, x_t, x_next)                     # {metric: [B]} of o_{t+1}
    x_next_in = model.as_input(pred, x_true_next)                # optional: feed pred back
    x = model.prepare_inputs(x)                                  # optional batched precompute
    feats = model.memory_features(state)                         # optional: {layer: [B, F]}
    state2 = copy_state(state)                                   # cheap fork for rollouts

``batch`` is a dict of tensors [B, L+1, ...] for ``model.train_keys`` (one step of overlap, so
that L inputs have L targets); ``loss`` returns the mean loss over the segment's targets, a dict
of floats to log, and the state after its L inputs (the trainer detaches it and carries it into
the next segment: block recurrence). ``x_t`` / ``x_next`` are dicts of tensors [B, ...] for
``model.eval_keys``. A model class registers with ``@register("name")`` in its own file; its
``Config`` is a frozen dataclass of what changes the model (runtime knobs such as the GSA chunk
length are passed separately and may change on resume), ``presets`` its sizes at each preset
and ``default_preset`` the one ``l2world train`` uses without ``--preset``.

Registry: every module of this package is imported on the first look-up (a built-in model is
one new file in ``models/``), then every entry point of the group ``l2world.models`` (a model
in another package: ``[project.entry-points."l2world.models"] name = "pkg.module"``).
"""

from __future__ import annotations

import copy
import importlib
import pkgutil
from dataclasses import asdict, fields
from typing import ClassVar

import torch
import torch.nn as nn

from l2world.data.spec import DataSpec
from l2world.errors import L2WorldError


class ModelError(L2WorldError, ValueError):
    """An unknown model name, or data whose spec the model cannot use."""


class WorldModel(nn.Module):
    """Base class of every registered world model (see the module docstring for the contract)."""

    name: ClassVar[str] = ""
    Config: ClassVar[type]
    # {preset name: {Config field: value}}: the model's sizes at each preset that it supports
    # (run_config.py holds the data, optim and runtime keys of the shared presets); a preset
    # it does not list is refused for it
    presets: ClassVar[dict[str, dict]] = {}
    default_preset: ClassVar[str] = ""  # the preset used without --preset (paper scale)
    # one of the paper's baselines (Sec. 4.2): trained beside L2World by `demo maze
    # --with-baselines` and `bench model`, named in the report's baseline note
    baseline: ClassVar[bool] = False

    def __init__(self, cfg, spec: DataSpec):
        super().__init__()
        self.cfg, self.spec = cfg, spec

    @classmethod
    def build(cls, cfg, spec: DataSpec, chunk_size: int = 16) -> WorldModel:
        cls.check_spec(spec, "train")
        return cls(cfg, spec, chunk_size)

    @classmethod
    def check_spec(cls, spec: DataSpec, use: str) -> None:
        """Raise ModelError when data with ``spec`` cannot be used for ``use`` ("train" or
        "eval")."""
        raise NotImplementedError

    @property
    def train_keys(self) -> tuple[str, ...]:
        raise NotImplementedError

    def eval_keys(self, spec: DataSpec) -> tuple[str, ...]:
        raise NotImplementedError

    def prepare(self) -> None:
        """Called once on a fresh run before training (e.g. load frozen pre-trained parts)."""

    def init_state(self, batch_size: int, device=None):
        return None

    def loss(self, batch: dict, state):
        raise NotImplementedError

    def step(self, x: dict, state):
        raise NotImplementedError

    def prepare_inputs(self, x: dict) -> dict:
        """Whole trajectories x {key: [B, T, ...]} -> the same with anything ``step`` would
        compute per step precomputed in large batches (e.g. frame encodings); optional."""
        return x

    def errors(self, pred, x: dict, x_next: dict) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def as_input(self, pred, x_true: dict) -> dict:
        """Optional, for k-step rollouts: the next step's input built from the prediction
        ``pred`` of o_{t+1} (as ``step`` returned it) and the true step dict ``x_true`` of t+1,
        of which only the action and episode keys may be used (never its observation)."""
        raise ModelError(f"model {self.name!r} cannot feed back its predictions (no as_input): "
                         "evaluate with --horizons 1")

    def memory_features(self, state) -> dict[int, torch.Tensor]:
        """Optional, for ``l2world diagnose memory-map``: the recurrent memory of the state
        after a step, {layer l (1-based): [B, F] features}."""
        raise ModelError(f"model {self.name!r} exposes no memory (no memory_features): "
                         "diagnose memory-map needs a recurrent model that implements it")

    def config_dict(self) -> dict:
        return asdict(self.cfg)

    def trainable_parameters(self):
        return [p for p in self.parameters() if p.requires_grad]


def copy_state(state):
    """A deep copy of a (nested list/tuple of) state tensors, for forked rollouts."""
    if state is None:
        return None
    if isinstance(state, torch.Tensor):
        return state.clone()
    if isinstance(state, (list, tuple)):
        return type(state)(copy_state(s) for s in state)
    return copy.deepcopy(state)


_REGISTRY: dict[str, type[WorldModel]] = {}
_loaded = False


def _check_presets(name: str, cls: type[WorldModel]) -> None:
    """A model's presets set only fields of its Config, and its default preset is one of them
    (a mistake here is the model author's: it fails at import, with the model's name)."""
    if cls.default_preset not in cls.presets:
        raise RuntimeError(f"world model {name!r}: default_preset {cls.default_preset!r} is not "
                           f"one of its presets ({', '.join(cls.presets) or 'none'})")
    known = {f.name for f in fields(cls.Config)}
    for preset, sizes in cls.presets.items():
        if set(sizes) - known:
            raise RuntimeError(f"world model {name!r}, preset {preset!r}: "
                               f"{sorted(set(sizes) - known)} are not fields of its Config")


def register(name: str):
    def wrap(cls):
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise RuntimeError(f"world model {name!r} registered twice")
        _check_presets(name, cls)
        cls.name = name
        _REGISTRY[name] = cls
        return cls
    return wrap


def _load_models() -> None:
    """Import every module of this package and every ``l2world.models`` entry point, once:
    the models register themselves."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    from importlib.metadata import entry_points

    import l2world.models as package
    for info in pkgutil.iter_modules(package.__path__, f"{package.__name__}."):
        if not info.ispkg:
            importlib.import_module(info.name)
    for ep in entry_points(group="l2world.models"):
        ep.load()


def model_names() -> list[str]:
    _load_models()
    return sorted(_REGISTRY)


def baseline_names() -> list[str]:
    """The registered models that are baselines of the paper (``WorldModel.baseline``)."""
    return [n for n in model_names() if _REGISTRY[n].baseline]


def get_model(name: str) -> type[WorldModel]:
    _load_models()
    if name not in _REGISTRY:
        raise ModelError(f"unknown model {name!r}; registered: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name]


# The model trained by default on each observation kind.
DEFAULT_MODEL = {"raw": "l2world-raw", "latent": "l2world-image"}


def default_model_for(spec: DataSpec) -> str:
    if spec.obs_kind not in DEFAULT_MODEL:
        raise ModelError(
            f"no default model for {spec.obs_kind!r} observations"
            + (": train a VAE (l2world train-vae) and encode the frames (l2world encode) first, "
               "then train on the latent store" if spec.obs_kind == "image" else ""))
    return DEFAULT_MODEL[spec.obs_kind]
