"""Observation input and output of the baselines (``dreamer``, ``nwm``), in the units and with the
metrics of L2World's own models, so that every model is scored by the same code:

- raw vectors (cart-pole): z = (o - mean) / scale with the spec's constants, errors and
  feedback exactly as ``l2world-raw`` (``models/world_model.py``);
- VAE latents (maze): s_t of the latent store, and at evaluation frames encoded and predictions
  decoded by the frozen VAE kept in the checkpoint, errors exactly as ``l2world-image``
  (``models/image.py``: latent MSE, PSNR, SSIM, copy-last and VAE references).

The methods are those two models' own functions, called on the baseline (they read only
``spec``, ``vae``, ``obs_mean``/``obs_scale`` and ``check_spec``), so there is one
implementation of each metric.
"""

from __future__ import annotations

import torch

from l2world.data.spec import DataSpec
from l2world.models.base import ModelError
from l2world.models.image import ImageWorldModel
from l2world.models.vae import VAE, VAEConfig
from l2world.models.world_model import RawWorldModel


class BaselineIO:
    """Mixin for a ``WorldModel`` trained on raw vectors or on a latent store."""

    def _init_obs(self, spec: DataSpec) -> int:
        """Set up the frozen VAE (latent) or the normalisation (raw); returns O, the size of
        one observation in model units."""
        self.latent = spec.obs_kind == "latent"
        if self.latent:
            self.vae = VAE(VAEConfig(**spec.extra["vae"]["config"]))
            self.vae.requires_grad_(False)
        else:
            n = spec.obs_shape[0]
            self.register_buffer("obs_mean", torch.tensor(spec.obs_mean or (0.0,) * n),
                                 persistent=False)
            self.register_buffer("obs_scale", torch.tensor(spec.obs_scale or (1.0,) * n),
                                 persistent=False)
        return spec.obs_shape[0]

    @classmethod
    def check_spec(cls, spec: DataSpec, use: str) -> None:
        if spec.obs_kind == "raw" and len(spec.obs_shape) == 1:
            return
        if spec.obs_kind == "latent" and "vae" in spec.extra:
            return
        if use == "eval" and spec.obs_kind == "image":
            return  # frames for a latent-trained model; eval_keys checks the resolution
        raise ModelError(f"{cls.name} trains on raw vector observations or a latent store "
                         f"(l2world encode), the data holds {spec.obs_kind} "
                         f"{list(spec.obs_shape)}")

    @property
    def train_keys(self) -> tuple[str, ...]:
        if self.latent:
            return (self.spec.obs_key, self.spec.action_key)
        return self.spec.step_keys

    def eval_keys(self, spec: DataSpec) -> tuple[str, ...]:
        if self.latent:
            return ImageWorldModel.eval_keys(self, spec)
        if spec.obs_kind != "raw":
            raise ModelError(f"a {self.name} model trained on raw vectors cannot evaluate "
                             f"{spec.obs_kind} data")
        return RawWorldModel.eval_keys(self, spec)

    def prepare(self) -> None:
        if self.latent:
            ImageWorldModel.prepare(self)

    def train(self, mode: bool = True):
        super().train(mode)
        if self.latent:
            self.vae.eval()  # frozen: never in training mode
        return self

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_scale

    _latent = ImageWorldModel._latent  # s_t of a step dict (read by l2world-image's errors)

    def observation(self, x: dict) -> torch.Tensor:
        """o_t in model units [..., O]: normalised raw state, or the latent s_t (frames are
        encoded by the frozen VAE)."""
        if self.latent:
            return self._latent(x)
        return self.normalise(x[self.spec.obs_key].float())

    def flag(self, x: dict, key: str | None) -> torch.Tensor:
        """A bool episode mark of x (``spec.reset_key`` or ``terminated_key``), False if the
        data has none; shaped like the action."""
        a = x[self.spec.action_key]
        return x[key].bool() if key and key in x else torch.zeros_like(a, dtype=torch.bool)

    def prepare_inputs(self, x: dict) -> dict:
        return ImageWorldModel.prepare_inputs(self, x) if self.latent else x

    def errors(self, pred, x: dict, x_next: dict) -> dict[str, torch.Tensor]:
        """Per trajectory [B]; ``pred`` is o_hat_{t+1} in model units [B, O]."""
        if self.latent:
            return ImageWorldModel.errors(self, pred, x, x_next)
        return RawWorldModel.errors(self, pred, x, x_next)

    def feedback(self, pred, x_true: dict) -> dict:
        """The next step's input from the prediction [B, O] and the true action (as_input)."""
        if self.latent:
            return ImageWorldModel.as_input(self, pred, x_true)
        return RawWorldModel.as_input(self, pred, x_true)
