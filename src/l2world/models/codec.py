"""Observation codecs: how a world model reads o_t and scores its prediction of o_{t+1}, in the
units of L2World's own models, so that every model is scored by the same code.

    codec = make_codec(spec)               # from the training data's spec
    O = codec.size                         # size of o_t in model units
    z = codec.observation(x)               # o_t in model units [..., O]
    x = codec.prepare_inputs(x)            # evaluation: all frames encoded once, in batches
    err = codec.errors(pred, x_t, x_next)  # {metric: [B]} of pred = o_hat_{t+1} [B, O]
    x_in = codec.feedback(pred, x_true)    # the next step's input for a k-step rollout

- ``RawCodec`` (raw vectors, cart-pole and top-down mazes): z = (o - mean) / scale with the
  spec's constants; errors: the normalised MSE ``mse`` (NaN after an episode end), and
  ``mse_copy_last`` where the spec asks for that reference.
- ``LatentCodec`` (a latent store, mazes): o_t is the VAE latent s_t; at evaluation frames are
  encoded and predictions decoded by the frozen VAE of the checkpoint; errors: ``latent_mse``,
  and on frames ``psnr``, ``pixel_mse``, ``ssim`` and the references ``psnr_copy_last`` (o_t
  copied) and ``psnr_vae`` (the VAE's reconstruction of o_{t+1}, the ceiling of a latent model).

``CodecWorldModel`` is the base of every model that reads its data through a codec
(``l2world-raw``, ``l2world-image``, ``dreamer``, ``nwm``): it makes ``self.codec`` from the
training spec and answers the protocol's data calls (``train_keys``, ``eval_keys``,
``prepare``, ``prepare_inputs``, ``errors``, ``as_input``) with it, so there is one
implementation of each metric. A codec is an ``nn.Module`` owned by the model, so its tensors
move with it, and adds no key to the model's state dict: the normalisation constants are
non-persistent buffers (they come from the spec), and the frozen VAE is registered by the model
itself as ``model.vae``, the ``vae.*`` keys every checkpoint has (``train/run.py`` skips them
when it warm-starts).
"""

from __future__ import annotations

import torch
import torch.nn as nn

from l2world.data.spec import DataSpec
from l2world.models.base import ModelError, WorldModel
from l2world.models.ssim import ssim
from l2world.models.vae import VAE, VAEConfig, frames_to_input, psnr, read_checkpoint


class FrozenVAE(VAE):
    """The stage-1 VAE inside a world model: no gradients, never in training mode."""

    def __init__(self, cfg: VAEConfig):
        super().__init__(cfg)
        self.requires_grad_(False)
        self.eval()

    def train(self, mode: bool = True):
        return super().train(False)


class RawCodec(nn.Module):
    """Raw state vectors [..., O] in the spec's units: z = (o - mean) / scale."""

    latent = False
    vae = None

    def __init__(self, spec: DataSpec):
        super().__init__()
        self.spec, self.size = spec, spec.obs_shape[0]
        n = self.size
        self.register_buffer("obs_mean", torch.tensor(spec.obs_mean or (0.0,) * n),
                             persistent=False)
        self.register_buffer("obs_scale", torch.tensor(spec.obs_scale or (1.0,) * n),
                             persistent=False)

    @property
    def train_keys(self) -> tuple[str, ...]:
        return self.spec.step_keys

    def eval_keys(self, spec: DataSpec) -> tuple[str, ...]:
        """The keys of evaluation data ``spec`` (after the model's own ``check_spec``)."""
        if spec.obs_kind != "raw":
            raise ModelError(f"a model trained on raw vectors cannot evaluate {spec.obs_kind} "
                             "data")
        if spec.obs_shape != self.spec.obs_shape or spec.n_actions > self.spec.n_actions:
            raise ModelError(f"evaluation data {list(spec.obs_shape)} obs / {spec.n_actions} "
                             f"actions do not fit a model of {list(self.spec.obs_shape)} / "
                             f"{self.spec.n_actions}")
        return spec.step_keys

    def prepare(self) -> None:
        """Nothing to load."""

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_scale

    def observation(self, x: dict) -> torch.Tensor:
        return self.normalise(x[self.spec.obs_key].float())

    def prepare_inputs(self, x: dict, chunk: int = 512) -> dict:
        return x

    def errors(self, pred, x: dict, x_next: dict) -> dict[str, torch.Tensor]:
        """{"mse": normalised MSE [B]}, NaN where the step from o_t ended the episode; with
        "copy_last" in the spec's ``extra["references"]`` (the top-down maze vectors) also
        "mse_copy_last", the same error of predicting o_{t+1} = o_t (the reference line)."""
        truth = self.normalise(x_next[self.spec.obs_key])
        out = {"mse": ((pred - truth) ** 2).mean(-1)}
        if "copy_last" in self.spec.extra.get("references", ()):
            out["mse_copy_last"] = ((self.normalise(x[self.spec.obs_key]) - truth) ** 2).mean(-1)
        key = self.spec.terminated_key
        if key is not None:
            ended = x[key].bool()
            out = {k: torch.where(ended, torch.full_like(v, float("nan")), v)
                   for k, v in out.items()}
        return out

    def feedback(self, pred, x_true: dict) -> dict:
        """Prediction z_hat [B, O] (normalised) -> the next step's input in o units, with the
        true action; reset 0, because the predicted state continues the episode."""
        s = self.spec
        x = {**x_true, s.obs_key: pred * self.obs_scale + self.obs_mean}
        if s.reset_key:
            x[s.reset_key] = torch.zeros_like(x_true[s.reset_key])
        return x


class LatentCodec(nn.Module):
    """VAE latents s_t [..., Z] of a latent store; frames [..., H, W, 3] go through ``vae``."""

    latent = True

    def __init__(self, spec: DataSpec):
        super().__init__()
        self.spec, self.size = spec, spec.obs_shape[0]
        # held, not registered as a submodule: the owning model registers it as ``vae``
        # (CodecWorldModel), so its weights keep the checkpoints' ``vae.*`` keys (registered
        # here too they would be saved twice, also as ``codec.vae.*``); it moves with the model
        object.__setattr__(self, "vae", FrozenVAE(VAEConfig(**spec.extra["vae"]["config"])))

    @property
    def train_keys(self) -> tuple[str, ...]:
        return (self.spec.obs_key, self.spec.action_key)

    def eval_keys(self, spec: DataSpec) -> tuple[str, ...]:
        """The keys of evaluation data ``spec`` (after the model's own ``check_spec``): frames
        at the VAE's resolution, or latents of the training store's size."""
        if spec.obs_kind == "image":
            res = self.vae.cfg.resolution
            if tuple(spec.obs_shape) != (res, res, 3):
                raise ModelError(f"evaluation frames {list(spec.obs_shape)} do not fit the "
                                 f"model's VAE ({res}x{res})")
        elif tuple(spec.obs_shape) != tuple(self.spec.obs_shape):
            raise ModelError(f"evaluation latents {list(spec.obs_shape)} do not fit the model "
                             f"({list(self.spec.obs_shape)})")
        if spec.n_actions > self.spec.n_actions:
            raise ModelError(f"evaluation data has {spec.n_actions} actions, the model "
                             f"{self.spec.n_actions}")
        return (spec.obs_key, spec.action_key)

    def prepare(self) -> None:
        """Load the frozen VAE that made the latent store, checking it is the same file."""
        info = self.spec.extra["vae"]
        path, ckpt, digest = read_checkpoint(info["path"])
        if digest != info["sha256"]:
            raise ModelError(f"{path}: sha256 {digest[:12]} differs from the {info['sha256'][:12]} "
                             "that encoded the latent store (the VAE changed since `encode`)")
        self.vae.load_state_dict(ckpt["model"])

    def observation(self, x: dict) -> torch.Tensor:
        """s_t [..., Z]: the stored (or ``prepare_inputs``-encoded) latent, else the encoding
        of x["frames"] [B, H, W, 3]."""
        if self.spec.obs_key in x and x[self.spec.obs_key].dtype != torch.uint8:
            return x[self.spec.obs_key].float()
        return self.vae.encode(frames_to_input(x["frames"]))[0]

    @torch.no_grad()
    def prepare_inputs(self, x: dict, chunk: int = 512) -> dict:
        """Encode every frame of x["frames"] [B, T, H, W, 3] once, in batches of ``chunk``."""
        if "frames" not in x or self.spec.obs_key in x:
            return x
        frames = x["frames"]
        flat = frames.flatten(0, 1)
        z = torch.cat([self.vae.encode(frames_to_input(flat[i:i + chunk]))[0]
                       for i in range(0, len(flat), chunk)])
        return {**x, self.spec.obs_key: z.view(*frames.shape[:2], -1)}

    @torch.no_grad()
    def errors(self, pred, x: dict, x_next: dict) -> dict[str, torch.Tensor]:
        """Per trajectory [B]: latent MSE; with frames also PSNR (peak 1, per frame) and pixel
        MSE of g_I(s_hat), plus two references: copying o_t, and the VAE's own reconstruction
        of o_{t+1} (the ceiling of any latent model)."""
        target = self.observation(x_next)
        out = {"latent_mse": ((pred - target) ** 2).mean(-1)}
        if "frames" in x_next:
            truth = frames_to_input(x_next["frames"])
            img = self.vae.decode(pred)
            out["psnr"] = psnr(img, truth)
            out["pixel_mse"] = ((img - truth) ** 2).flatten(1).mean(1)
            out["ssim"] = ssim(img, truth)
            out["psnr_copy_last"] = psnr(frames_to_input(x["frames"]), truth)
            out["psnr_vae"] = psnr(self.vae.decode(target), truth)
        return out

    def feedback(self, pred, x_true: dict) -> dict:
        """Predicted latent s_hat [B, Z] -> the next step's input, with the true action."""
        return {self.spec.obs_key: pred, "action": x_true["action"]}


def make_codec(spec: DataSpec) -> RawCodec | LatentCodec:
    """The codec of a model trained on ``spec``: a latent store or raw vectors."""
    return LatentCodec(spec) if spec.obs_kind == "latent" else RawCodec(spec)


class CodecWorldModel(WorldModel):
    """A world model whose observation input and output are its codec's: raw vectors or a
    latent store for training, and frames of the same mazes at evaluation. A subclass builds
    its network after ``super().__init__`` (``self.codec.size`` is O, the size of o_t in model
    units) and writes ``loss`` and ``step``; it may narrow ``check_spec``."""

    def __init__(self, cfg, spec: DataSpec):
        super().__init__(cfg, spec)
        self.codec = make_codec(spec)
        # registered on the model (None on raw data): its weights are the checkpoint's vae.*
        self.vae = self.codec.vae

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
        return self.codec.train_keys

    def eval_keys(self, spec: DataSpec) -> tuple[str, ...]:
        self.check_spec(spec, "eval")
        return self.codec.eval_keys(spec)

    def prepare(self) -> None:
        self.codec.prepare()

    def prepare_inputs(self, x: dict, chunk: int = 512) -> dict:
        """Whole trajectories with every frame encoded once, in batches of ``chunk``."""
        return self.codec.prepare_inputs(x, chunk)

    def errors(self, pred, x: dict, x_next: dict) -> dict[str, torch.Tensor]:
        """Per trajectory [B] of ``pred`` = o_hat_{t+1} [B, O] in model units."""
        return self.codec.errors(pred, x, x_next)

    def as_input(self, pred, x_true: dict) -> dict:
        return self.codec.feedback(pred, x_true)

    def flag(self, x: dict, key: str | None) -> torch.Tensor:
        """A bool episode mark of x (``spec.reset_key`` or ``terminated_key``), False if the
        data has none; shaped like the action."""
        a = x[self.spec.action_key]
        return x[key].bool() if key and key in x else torch.zeros_like(a, dtype=torch.bool)
