"""Config and presets of ``l2world train-vae`` (stage 1; docs/vae.md). One frozen dataclass:
the model fields build a ``VAEConfig``, the rest steer the optimisation and the run."""

from __future__ import annotations

from dataclasses import dataclass, fields

from l2world.config import ConfigError
from l2world.models.vae import VAEConfig

# Settings that do not change what a run computes: a run may resume with other values.
RUNTIME_KEYS = ("threads", "device")


@dataclass(frozen=True, kw_only=True)
class VAETrainConfig:
    # model (VAEConfig)
    resolution: int = 128  # must equal the frame set's resolution
    latent_dim: int = 1024
    channels: tuple[int, ...] = (32, 64, 128)
    blocks_per_stage: int = 2
    bottleneck_blocks: int = 2
    latent_channels: int = 64
    groups: int = 8
    # loss: mean_pixels (o - g(z))^2 + kl_weight(step) * KL, kl_weight ramped 0 -> kl_weight
    kl_weight: float = 1e-7  # lambda; the reference code's final value
    kl_warmup_steps: int = 1000  # linear ramp of lambda from 0 (reference code: a ramp too)
    # optimisation (paper, appendix B.3: AdamW, batch 400, 50 epochs, lr 3e-4)
    batch_size: int = 400  # frames per step, sampled uniformly from the training frames
    max_steps: int = 0  # optimizer steps; 0: from epochs
    epochs: float = 50.0  # passes over the training frames (used when max_steps is 0)
    lr: float = 3e-4
    lr_final: float = 3e-5  # cosine decay after warm-up down to this
    warmup_steps: int = 500
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    # data
    holdout_frac: float = 0.05  # fraction of trajectories held out (at least 1) for PSNR
    eval_frames: int = 512  # held-out frames (fixed) scored at every eval
    # run
    seed: int = 0
    eval_every: int = 200  # steps between held-out PSNR evals (and the PNG grid)
    log_every: int = 20
    ckpt_every: int = 200
    grid_frames: int = 8  # columns of the reconstruction grid PNG
    channels_last: bool = False  # NHWC memory format (docs/vae.md: train 1.13-1.36x on this CPU)
    bf16: bool = False  # bf16 autocast (docs/vae.md: ~10-15x slower on this AVX2 CPU)
    threads: int = 0  # torch threads; 0: torch's default
    device: str = "cpu"  # cpu, cuda, cuda:N or auto

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(self.channels))
        positive = ("batch_size", "eval_every", "log_every", "ckpt_every", "eval_frames",
                    "grid_frames")
        for key in positive:
            if getattr(self, key) < 1:
                raise ConfigError(f"VAETrainConfig.{key} must be >= 1, got {getattr(self, key)}")
        for key in ("max_steps", "kl_warmup_steps", "warmup_steps", "threads", "kl_weight",
                    "weight_decay", "epochs", "lr_final"):
            if getattr(self, key) < 0:
                raise ConfigError(f"VAETrainConfig.{key} must be >= 0, got {getattr(self, key)}")
        if self.lr <= 0 or self.grad_clip <= 0:
            key = "lr" if self.lr <= 0 else "grad_clip"
            raise ConfigError(f"VAETrainConfig.{key} must be > 0, got {getattr(self, key)}")
        if not 0 < self.holdout_frac < 1:
            raise ConfigError(f"VAETrainConfig.holdout_frac must be in (0, 1), "
                              f"got {self.holdout_frac}")
        if self.max_steps == 0 and self.epochs == 0:
            raise ConfigError("VAETrainConfig.epochs is 0 and max_steps is 0: nothing to train")
        self.model_config()  # validates the model fields, naming the key

    def model_config(self) -> VAEConfig:
        names = {f.name for f in fields(VAEConfig)}
        return VAEConfig(**{k: getattr(self, k) for k in names})


# cpu presets: sized so that one VAE trains in ~5 minutes on this project's 2-core CPU
# (docs/vae.md). threads=1: on the shared, busy 2-core machine 2 threads ran far slower than 1.
PRESETS: dict[str, dict] = {
    "maze-paper": {},  # the paper's 128x128 model, D = 1024, batch 400, 50 epochs, lr 3e-4
    # paper: widths 32/64/128, 2 blocks per stage, D = 1024; here: half the widths, 1 block per
    # stage and Z = 128 / 256, because the paper's widths run at ~12 frames/s on this CPU.
    "cpu32": {"resolution": 32, "latent_dim": 128, "channels": (16, 32, 64),
              "blocks_per_stage": 1, "latent_channels": 16, "batch_size": 64, "max_steps": 1500,
              "lr": 1e-3, "lr_final": 1e-4, "warmup_steps": 100, "kl_warmup_steps": 500,
              "eval_every": 250, "ckpt_every": 250, "threads": 1, "channels_last": True},
    "cpu64": {"resolution": 64, "latent_dim": 256, "channels": (16, 32, 64),
              "blocks_per_stage": 1, "latent_channels": 16, "batch_size": 32, "max_steps": 1500,
              "lr": 1e-3, "lr_final": 1e-4, "warmup_steps": 100, "kl_warmup_steps": 500,
              "eval_every": 250, "ckpt_every": 250, "threads": 1, "channels_last": True},
    "tiny": {"resolution": 16, "latent_dim": 16, "channels": (8, 8), "blocks_per_stage": 1,
             "bottleneck_blocks": 1, "latent_channels": 8, "groups": 4, "batch_size": 16,
             "max_steps": 30, "lr": 3e-3, "lr_final": 3e-4, "warmup_steps": 3,
             "kl_warmup_steps": 5, "eval_every": 10, "log_every": 5, "ckpt_every": 10,
             "eval_frames": 32, "grid_frames": 4, "threads": 1},
}
