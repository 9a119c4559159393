"""Stage 1 of the image world model: the ResNet VAE f_I / g_I (paper Sec. 3.4, appendix B.2).

    s_t, sigma_t = f_I(o_t)          o_t [N, 3, H, W] in [0, 1]  ->  [N, Z], [N, Z]
    o_hat_t      = g_I(s_t)          [N, Z]                      ->  [N, 3, H, W] in [0, 1]
    L_o = mean_pixels (o - g_I(z))^2 + lambda * KL(N(s, sigma) || N(0, 1)),  z ~ N(s, sigma)

Encoder (paper: "9 convolution layers and 8 residual blocks"): a stem conv; per stage a 3x3
conv to the stage's width, a 4x4 stride-2 conv and ``blocks_per_stage`` residual blocks; then
``bottleneck_blocks`` residual blocks, a 3x3 conv and a 1x1 conv to ``latent_channels``; a
linear layer gives mean (through LayerNorm, as the reference code) and std. With 3 stages of 2
blocks plus 2 that is 1 + 6 + 2 = 9 convs and 8 blocks. Decoder (paper: "1 convolution layer,
8 residual blocks, and 3 transposed-convolution layers"): a linear layer back to the bottleneck
grid, one 3x3 conv, ``bottleneck_blocks`` blocks, then per stage (coarse to fine) its blocks
and a 4x4 stride-2 transposed conv, the last one to RGB, and a sigmoid.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from l2world.config import ConfigError
from l2world.errors import L2WorldError

MIN_STD = 1e-4  # sigma = softplus(.) + MIN_STD keeps std > 0 and log(std) finite
# A fresh head gives sigma ~ 0.01 rather than softplus(0) ~ 0.7: next to a LayerNorm'd mean of
# unit scale, sigma ~ 0.7 hides the code in noise and the recon loss must first shrink it (with
# lambda ~ 1e-7 nothing pushes it back up); measured in docs/vae.md.
INIT_STD_BIAS = -4.6  # softplus(-4.6) ~ 0.01


@dataclass(frozen=True, kw_only=True)
class VAEConfig:
    resolution: int = 128  # H = W of the frames, pixels
    latent_dim: int = 1024  # Z, the paper's D
    channels: tuple[int, ...] = (32, 64, 128)  # width per stride-2 stage, fine to coarse
    blocks_per_stage: int = 2  # residual blocks in each stage (encoder and decoder)
    bottleneck_blocks: int = 2  # residual blocks at the coarsest grid (each side)
    latent_channels: int = 64  # channels of the grid flattened into the linear head
    groups: int = 8  # GroupNorm groups (per-frame normalisation: encode(x) ignores the batch)

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        for key in ("resolution", "latent_dim", "latent_channels", "groups"):
            if getattr(self, key) < 1:
                raise ConfigError(f"VAEConfig.{key} must be >= 1, got {getattr(self, key)}")
        for key in ("blocks_per_stage", "bottleneck_blocks"):
            if getattr(self, key) < 0:
                raise ConfigError(f"VAEConfig.{key} must be >= 0, got {getattr(self, key)}")
        if not self.channels or min(self.channels) < 1:
            raise ConfigError(f"VAEConfig.channels must be positive widths, got {self.channels}")
        down = 2 ** len(self.channels)
        if self.resolution % down:
            raise ConfigError(f"VAEConfig.resolution={self.resolution} must be divisible by "
                              f"2**len(channels)={down}")
        bad = [c for c in (*self.channels, self.latent_channels) if c % self.groups]
        if bad:
            raise ConfigError(f"VAEConfig.groups={self.groups} must divide every width "
                              f"(channels, latent_channels); {bad} are not multiples")

    @property
    def grid(self) -> int:
        """Side of the coarsest feature grid."""
        return self.resolution // 2 ** len(self.channels)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d


class ResBlock(nn.Module):
    """x + conv(silu(norm(conv(silu(norm(x)))))), the second conv zero-initialised so that a
    fresh block is the identity (deep stacks train without tuning)."""

    def __init__(self, c: int, groups: int):
        super().__init__()
        self.n1, self.n2 = nn.GroupNorm(groups, c), nn.GroupNorm(groups, c)
        self.c1, self.c2 = nn.Conv2d(c, c, 3, padding=1), nn.Conv2d(c, c, 3, padding=1)
        nn.init.zeros_(self.c2.weight)
        nn.init.zeros_(self.c2.bias)

    def forward(self, x):
        return x + self.c2(F.silu(self.n2(self.c1(F.silu(self.n1(x))))))


def _blocks(n: int, c: int, groups: int) -> list[nn.Module]:
    return [ResBlock(c, groups) for _ in range(n)]


class VAE(nn.Module):
    """The ResNet VAE. ``encode`` gives (s, sigma); ``decode`` maps a latent back to pixels."""

    def __init__(self, cfg: VAEConfig):
        super().__init__()
        self.cfg = cfg
        ch, g = cfg.channels, cfg.groups
        enc: list[nn.Module] = [nn.Conv2d(3, ch[0], 3, padding=1)]
        prev = ch[0]
        for c in ch:
            enc += [nn.Conv2d(prev, c, 3, padding=1), nn.SiLU(),
                    nn.Conv2d(c, c, 4, stride=2, padding=1), *_blocks(cfg.blocks_per_stage, c, g)]
            prev = c
        enc += [*_blocks(cfg.bottleneck_blocks, prev, g), nn.GroupNorm(g, prev), nn.SiLU(),
                nn.Conv2d(prev, prev, 3, padding=1), nn.SiLU(),
                nn.Conv2d(prev, cfg.latent_channels, 1)]
        self.encoder = nn.Sequential(*enc)
        flat = cfg.latent_channels * cfg.grid ** 2
        self.to_latent = nn.Linear(flat, 2 * cfg.latent_dim)
        with torch.no_grad():
            self.to_latent.bias[cfg.latent_dim:].fill_(INIT_STD_BIAS)
        self.mean_norm = nn.LayerNorm(cfg.latent_dim)
        self.from_latent = nn.Linear(cfg.latent_dim, flat)
        dec: list[nn.Module] = [nn.Conv2d(cfg.latent_channels, ch[-1], 3, padding=1),
                                *_blocks(cfg.bottleneck_blocks, ch[-1], g)]
        for i in reversed(range(len(ch))):
            out = ch[i - 1] if i > 0 else 3
            dec += [*_blocks(cfg.blocks_per_stage, ch[i], g), nn.GroupNorm(g, ch[i]), nn.SiLU(),
                    nn.ConvTranspose2d(ch[i], out, 4, stride=2, padding=1)]
        self.decoder = nn.Sequential(*dec)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [N, 3, H, W] in [0, 1] -> mean s [N, Z], std sigma [N, Z] (> 0), float32."""
        h = self.encoder(x * 2 - 1).flatten(1)
        m, s = self.to_latent(h).float().chunk(2, dim=-1)
        return self.mean_norm(m), F.softplus(s) + MIN_STD

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """z [N, Z] -> image [N, 3, H, W] in [0, 1]."""
        c, g = self.cfg.latent_channels, self.cfg.grid
        h = self.from_latent(z).view(z.shape[0], c, g, g)
        return torch.sigmoid(self.decoder(h).float())

    def forward(self, x: torch.Tensor, sample: bool = True):
        """x [N, 3, H, W] -> (reconstruction [N, 3, H, W], mean [N, Z], std [N, Z]); the
        decoder reads z = s + sigma * eps (reparameterisation) when ``sample``, else s."""
        mean, std = self.encode(x)
        z = mean + std * torch.randn_like(std) if sample else mean
        return self.decode(z), mean, std


def kl_standard_normal(mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, std^2) || N(0, 1)) summed over the last dim: [..., Z] -> [...]."""
    return 0.5 * (mean ** 2 + std ** 2 - 1 - 2 * torch.log(std)).sum(-1)


def vae_loss(vae: VAE, x: torch.Tensor, kl_weight: float) -> tuple[torch.Tensor, dict]:
    """The paper's L_o on a batch x [N, 3, H, W]: per-pixel squared error (the squared L2 norm
    over the 3HW values divided by 3HW, averaged over frames) + kl_weight * KL (summed over
    the Z dims, averaged over frames). Returns (loss, {"mse", "kl"} as floats)."""
    recon, mean, std = vae(x)
    mse = ((recon - x.float()) ** 2).mean()
    kl = kl_standard_normal(mean, std).mean()
    return mse + kl_weight * kl, {"mse": float(mse.detach()), "kl": float(kl.detach())}


def frames_to_input(frames: torch.Tensor) -> torch.Tensor:
    """uint8 frames [..., H, W, 3] -> float [..., 3, H, W] in [0, 1], on the frames' device."""
    if frames.dtype != torch.uint8:
        raise L2WorldError(f"frames_to_input: expected uint8 frames, got {frames.dtype}")
    return frames.movedim(-1, -3).float().div_(255.0)


def psnr(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """PSNR in dB with peak 1.0, per frame: [N, 3, H, W] x2 -> [N] (average it afterwards)."""
    mse = ((a.float() - b.float()) ** 2).flatten(1).mean(1)
    return 10 * torch.log10(1.0 / mse.clamp_min(1e-10))


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


class VAEError(L2WorldError):
    """A VAE checkpoint or run directory that cannot be loaded."""


def checkpoint_path(path: str | Path) -> Path:
    """A train-vae run dir -> its ``ckpt.pt``; a file is returned as is."""
    p = Path(path)
    if p.is_dir():
        p = p / "ckpt.pt"
    if not p.is_file():
        raise VAEError(f"{p}: no VAE checkpoint (give a train-vae run dir or its ckpt.pt)")
    return p


def read_checkpoint(path: str | Path) -> tuple[Path, dict, str]:
    """(file, checkpoint dict, sha256 of the file) of a VAE checkpoint or run dir."""
    p = checkpoint_path(path)
    data = p.read_bytes()
    try:
        import io
        ckpt = torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 -- any unpickling failure means "not a checkpoint"
        raise VAEError(f"{p}: unreadable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(ckpt, dict) or "vae_config" not in ckpt or "model" not in ckpt:
        raise VAEError(f"{p}: not a train-vae checkpoint (no vae_config/model)")
    return p, ckpt, hashlib.sha256(data).hexdigest()


def load_vae(path: str | Path) -> tuple[VAE, dict]:
    """A trained VAE from a train-vae run dir or its checkpoint file, in eval mode on the CPU;
    info = {"path": str, "sha256": sha256 of the checkpoint file, "config": VAEConfig dict}."""
    p, ckpt, digest = read_checkpoint(path)
    try:
        cfg = VAEConfig(**ckpt["vae_config"])
    except TypeError as e:
        raise VAEError(f"{p}: vae_config does not fit this l2world's VAEConfig ({e})") from None
    vae = VAE(cfg)
    vae.load_state_dict(ckpt["model"])
    vae.eval()
    return vae, {"path": str(p.resolve()), "sha256": digest, "config": cfg.to_dict()}
