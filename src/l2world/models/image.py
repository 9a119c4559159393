"""L2World on images (paper Sec. 3.4, appendix B.2): the GSA stack over frozen VAE latents.

Stage 2 trains on a latent store (``l2world encode``): s_t, sigma_t = f_I(o_t) were computed once
by the frozen VAE. One token per step,

    x_t = f_S(s_t) + f_A(a_t)                     (f_S(s_t) -> learned m_mask where masked)
    h_t = f_theta(x_1..x_t)                       chunk-wise for training, recurrent at inference
    s_hat_{t+1}, sigma_hat_{t+1} = g_S(h_t)
    L_s = KL(N(s_{t+1}, sigma_{t+1}) || N(s_hat, sigma_hat))     per dimension, averaged
          [+ w_pix * mean (g_I(s_hat) - g_I(s_{t+1}))^2]

paper: L_s = - sum_t KL(...) (a sign typo: the KL is minimised). paper: separate observation and
action tokens; here: summed into one token (as the raw model), because it halves the sequence.
The optional pixel term goes through the frozen decoder; paper/reference: against the true frame
o_{t+1} (weight 0.90 vs 0.09 latent); here: against g_I(s_{t+1}), the decoded target, because
stage 2 reads only the latent store (no frames), and it is off by default (docs/model.md).

Masking (paper: "randomly mask the s_t of the input sequences at some positions"): per sequence
a rate r ~ U(mask_rate_min, mask_rate_max); spans of length U[mask_span_min, mask_span_max]
start at each step with probability r / mean span, and their inputs f_S(s_t) are replaced by a
learned vector; targets are unchanged and masked positions weigh ``mask_loss_weight`` in the
loss. Training only: ``step`` (evaluation) never masks.

Evaluation runs on a frame set with the VAE's resolution: the model encodes o_t with its frozen
encoder (the VAE's weights are part of the model's checkpoint) and decodes s_hat_{t+1}; frames,
metrics and feedback are ``models/codec.py``'s ``LatentCodec``, shared with the baselines.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from l2world.data.spec import DataSpec
from l2world.models.base import ModelError, register
from l2world.models.codec import CodecWorldModel
from l2world.models.sequence import SequenceConfig, SequenceModel, lever_options
from l2world.models.world_model import L2WORLD_SIZES, LatentDecoder, gsa_memory_features

MIN_SIGMA = 1e-3  # floor of the predicted std: keeps log(sigma_hat) and the KL finite


@dataclass(frozen=True, kw_only=True)
class ImageModelConfig:
    d_model: int = 1024  # D
    n_layers: int = 18  # L
    n_heads: int = 32  # d (head size D / d = 32)
    n_slots: int = 64  # l_M
    gate_logit_normalizer: float = 8.0  # tau in the GSA forget gate logsigmoid(.)/tau
    loss: str = "kl"  # "kl" (paper's Gaussian transition loss) or "mse" (on the means)
    pixel_loss_weight: float = 0.0  # w_pix of the decoded-latent pixel term
    mask_rate_min: float = 0.0  # per-sequence masking rate r ~ U(min, max)
    mask_rate_max: float = 0.0
    mask_span_min: int = 1  # masked spans of U[min, max] steps
    mask_span_max: int = 1
    mask_loss_weight: float = 1.0  # loss weight of targets whose input was masked
    long_memory_heads: int = 0  # heads per layer whose forget gates start near 1 (models/gsa.py)
    long_memory_bias: float = 6.0  # their initial gate-logit bias
    # the recall levers, as in l2world-raw (models.sequence, docs/model.md)
    mixers: str = ""  # per layer g (GSA) or a (causal softmax attention); "" = all GSA
    short_conv: int = 0  # causal depthwise conv kernel on every mixer's q, k, v (fla: 4)
    gate_half_life_min: float = 0.0  # > 0: GSA slots start at half-lives spread from this ...
    gate_half_life_max: float = 0.0  # ... to this many steps
    rope: bool = True  # RoPE in the attention layers
    lookup_init: bool = False  # attention layers start as a lookup of the previous step

    def __post_init__(self):
        for k in ("d_model", "n_layers", "n_heads", "n_slots", "mask_span_min"):
            if getattr(self, k) < 1:
                raise ModelError(f"model.{k} must be >= 1, got {getattr(self, k)}")
        if self.d_model % self.n_heads:
            raise ModelError(f"model.d_model={self.d_model} must be divisible by "
                             f"model.n_heads={self.n_heads}")
        if self.loss not in ("kl", "mse"):
            raise ModelError(f"model.loss must be 'kl' or 'mse', got {self.loss!r}")
        if not 0 <= self.mask_rate_min <= self.mask_rate_max < 1:
            raise ModelError(f"model.mask_rate_min/max must satisfy 0 <= min <= max < 1, got "
                             f"{self.mask_rate_min}/{self.mask_rate_max}")
        if not 0 <= self.long_memory_heads <= self.n_heads:
            raise ModelError(f"model.long_memory_heads must be in [0, n_heads], "
                             f"got {self.long_memory_heads}")
        if self.mask_span_max < self.mask_span_min:
            raise ModelError(f"model.mask_span_max={self.mask_span_max} < "
                             f"model.mask_span_min={self.mask_span_min}")
        for k in ("pixel_loss_weight", "mask_loss_weight", "gate_logit_normalizer"):
            if getattr(self, k) < 0:
                raise ModelError(f"model.{k} must be >= 0, got {getattr(self, k)}")
        self.sequence_config()  # checks the levers

    def sequence_config(self, chunk_size: int = 16) -> SequenceConfig:
        return SequenceConfig(
            d_model=self.d_model, n_layers=self.n_layers, n_heads=self.n_heads,
            n_slots=self.n_slots, gate_logit_normalizer=self.gate_logit_normalizer,
            chunk_size=chunk_size, long_memory_heads=self.long_memory_heads,
            long_memory_bias=self.long_memory_bias, **lever_options(self))


def gaussian_kl(mu_p, sigma_p, mu_q, sigma_q) -> torch.Tensor:
    """KL(N(mu_p, sigma_p^2) || N(mu_q, sigma_q^2)) per element."""
    return (torch.log(sigma_q / sigma_p) + (sigma_p ** 2 + (mu_p - mu_q) ** 2) / (2 * sigma_q ** 2)
            - 0.5)


def span_mask(B: int, T: int, rate: torch.Tensor, span_min: int, span_max: int,
              device=None) -> torch.Tensor:
    """bool [B, T]: spans of U[span_min, span_max] steps starting at each step with
    probability rate[b] / mean span, so that about a fraction rate[b] is masked."""
    mean_span = (span_min + span_max) / 2
    start = torch.rand(B, T, device=device) < (rate[:, None] / mean_span)
    length = torch.randint(span_min, span_max + 1, (B, T), device=device)
    t = torch.arange(T, device=device)
    end = torch.where(start, t + length, torch.zeros_like(length))
    return torch.cummax(end, dim=1).values > t


@register("l2world-image")
class ImageWorldModel(CodecWorldModel):
    """GSA world model over VAE latents; evaluates on frames through its frozen VAE."""

    Config = ImageModelConfig
    presets, default_preset = L2WORLD_SIZES, "maze-paper"

    def __init__(self, cfg: ImageModelConfig, spec: DataSpec, chunk_size: int = 16):
        super().__init__(cfg, spec)  # self.codec: a LatentCodec, self.vae its frozen VAE
        Z, d = spec.obs_shape[0], cfg.d_model
        self.obs_enc = nn.Sequential(nn.Linear(Z, d), nn.GELU(), nn.Linear(d, d))  # f_S
        self.act_enc = nn.Embedding(spec.n_actions, d)  # f_A
        self.mask_token = nn.Parameter(torch.zeros(d))
        self.seq = SequenceModel(cfg.sequence_config(chunk_size))
        self.latent_dec = LatentDecoder(d)  # g_S
        self.head = nn.Linear(d, 2 * Z)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    @classmethod
    def check_spec(cls, spec: DataSpec, use: str) -> None:
        if use == "train":
            if spec.obs_kind != "latent" or "vae" not in spec.extra:
                raise ModelError(
                    f"l2world-image trains on a latent store (l2world encode), the data holds "
                    f"{spec.obs_kind} observations")
        elif spec.obs_kind not in ("image", "latent"):
            raise ModelError(f"l2world-image evaluates on frames or latents, not {spec.obs_kind}")

    @property
    def train_keys(self) -> tuple[str, ...]:
        return (self.spec.obs_key, self.spec.extra.get("std_key", "latent_std"),
                self.spec.action_key)

    def _predict(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = self.head(self.latent_dec(h)).chunk(2, dim=-1)
        return mean, F.softplus(raw) + MIN_SIGMA

    def forward(self, s, action, mask=None, state=None, mode: str = "chunk"):
        """s [B, T, Z], action [B, T], mask bool [B, T] or None -> (s_hat [B, T, Z],
        sigma_hat [B, T, Z], state): the prediction of s_{t+1} at position t."""
        e = self.obs_enc(s)
        if mask is not None:
            e = torch.where(mask[..., None], self.mask_token.to(e.dtype), e)
        h, state = self.seq(e + self.act_enc(action.long()), state, mode=mode)
        return (*self._predict(h), state)

    def loss(self, batch: dict, state):
        cfg = self.cfg
        s, sigma = batch[self.train_keys[0]].float(), batch[self.train_keys[1]].float()
        action = batch[self.train_keys[2]]
        B, T1 = s.shape[:2]
        mask = None
        if cfg.mask_rate_max > 0:
            rate = cfg.mask_rate_min + (cfg.mask_rate_max - cfg.mask_rate_min) * torch.rand(
                B, device=s.device)
            mask = span_mask(B, T1 - 1, rate, cfg.mask_span_min, cfg.mask_span_max, s.device)
        mean, std, state = self(s[:, :-1], action[:, :-1], mask, state)
        target, target_std = s[:, 1:], sigma[:, 1:]
        if cfg.loss == "kl":
            per = gaussian_kl(target, target_std, mean, std).mean(-1)
        else:
            per = ((mean - target) ** 2).mean(-1)
        logs = {"latent_mse": float(((mean.detach() - target) ** 2).mean())}
        if cfg.pixel_loss_weight > 0:
            pix = ((self.vae.decode(mean.flatten(0, 1)) - self.vae.decode(target.flatten(0, 1)))
                   ** 2).flatten(1).mean(1).view(B, T1 - 1)
            per = per + cfg.pixel_loss_weight * pix
            logs["pixel_mse"] = float(pix.detach().mean())
        weight = torch.ones_like(per)
        if mask is not None:
            weight = torch.where(mask, cfg.mask_loss_weight, 1.0)
            logs["masked_fraction"] = float(mask.float().mean())
        # mean over B x L positions (not over the weights) keeps segments and ranks additive
        return (per * weight).sum() / per.numel(), logs, state

    @torch.no_grad()
    def step(self, x: dict, state=None):
        """x_t {frames uint8 [B, H, W, 3] (or latent_mean [B, Z]), action [B]} ->
        (s_hat of s_{t+1} [B, Z], state). Constant memory in t."""
        e = self.obs_enc(self.codec.observation(x)) + self.act_enc(x["action"].long())
        h, state = self.seq.step(e, state)
        return self._predict(h)[0], state

    def memory_features(self, state) -> dict[int, torch.Tensor]:
        return gsa_memory_features(state, self.seq.config.pattern)
