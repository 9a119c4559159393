"""NWM-style baseline (``--model nwm``; paper Sec. 4.2 and appendix B.3; Bar et al. 2025):
a conditional diffusion transformer (``models/cdit.py``) that predicts the next observation from
the previous F = 4 only.

    context  = tokens of o_{t-3..t}, each + frame embedding + embedding of its action
    c        = embed(diffusion step tau) + embed(a_t)                  adaLN conditioning
    eps_hat  = CDiT(x_tau, tau, context, c),  x_tau = sqrt(abar) o_{t+1} + sqrt(1 - abar) eps
    L        = mean (eps_hat - eps)^2                                   DDPM, 1000 steps

An observation is split into ``dit_tokens`` tokens of equal size: a VAE latent s_t [Z] into
tokens of Z / dit_tokens values, a raw cart-pole state into one token (``dit_tokens`` = 1).
Sampling is DDIM (eta = 0) over ``sample_steps`` steps (part of the model config, so it is in
every run's config.json and results), from noise of a fixed seed (``sample_seed``), with the
EMA weights: evaluation is deterministic and depends only on the window.

The evaluator's state is the window (o_{t-3..t}, a_{t-3..t}, reset_{t-3..t}); before four steps
were seen, the first observation fills the missing frames (with a "no action" index).
Rollouts feed back the model's own samples (``as_input``).

EMA: ``ema`` is a copy of the denoiser updated at the start of each optimizer step (the first
segment's ``loss`` in training mode) from the weights the previous step left, because the
trainer has no after-step hook; so it lags the weights by one step. Its decay warms up,
min(ema_decay, (1 + n) / (10 + n)) after n updates (DiT: a fixed 0.9999 over 400K steps; a CPU
run of 300 steps measured 17x worse with a fixed 0.99, docs/baselines.md). The EMA
weights and the update count are in the state dict (no gradients), so checkpoints carry them.

paper: NWM's own pretrained encoders (the SD-VAE latents of NWM), with only the diffusion layers
re-trained; here: our VAE's latents, because NWM's pretrained weights cannot be downloaded on
this project's machines, and then every model is scored through the same frozen decoder.
NWM: patches of a spatial latent; here: slices of our flat latent vector, because our VAE's
latent has no spatial layout. NWM: time-shift and action conditioning for arbitrary horizons;
here: one step ahead (k-step predictions are rollouts, as for every model).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn as nn

from l2world.data.spec import DataSpec
from l2world.models.base import ModelError, register
from l2world.models.codec import CodecWorldModel
from l2world.models.cdit import CDiT, Diffusion


@dataclass(frozen=True, kw_only=True)
class NWMConfig:
    # NWM's CDiT-XL (width 1152, 28 blocks, 16 heads) on 4 context frames
    dit_width: int = 1152  # W, token width
    dit_depth: int = 28  # CDiT blocks
    dit_heads: int = 16  # attention heads
    dit_tokens: int = 16  # N, tokens per observation (must divide its size)
    context_frames: int = 4  # F, frames the prediction sees (NWM: 4)
    diffusion_steps: int = 1000  # DDPM steps of the training schedule
    sample_steps: int = 50  # DDIM steps at evaluation
    ema_decay: float = 0.9999  # EMA of the weights, used for evaluation
    sample_seed: int = 0  # seed of the sampling noise (the same for every step)
    # |x_0| bound of every DDIM step's estimate, in model units (normalised states, latents);
    # 0 = off. Measured: without it 1.8 % of cart-pole predictions diverged (docs/baselines.md)
    x0_clip: float = 10.0

    def __post_init__(self):
        for k in ("dit_width", "dit_depth", "dit_heads", "dit_tokens", "context_frames",
                  "diffusion_steps", "sample_steps"):
            if getattr(self, k) < 1:
                raise ModelError(f"model.{k} must be >= 1, got {getattr(self, k)}")
        if self.dit_width % self.dit_heads:
            raise ModelError(f"model.dit_width={self.dit_width} must be divisible by "
                             f"model.dit_heads={self.dit_heads}")
        if self.sample_steps > self.diffusion_steps:
            raise ModelError(f"model.sample_steps={self.sample_steps} exceeds "
                             f"model.diffusion_steps={self.diffusion_steps}")
        if self.x0_clip < 0:
            raise ModelError(f"model.x0_clip must be >= 0, got {self.x0_clip}")
        if not 0 <= self.ema_decay < 1:
            raise ModelError(f"model.ema_decay must be in [0, 1), got {self.ema_decay}")


class Denoiser(nn.Module):
    """eps_hat from the noised target, the diffusion step and the window."""

    def __init__(self, cfg: NWMConfig, obs_dim: int, n_actions: int):
        super().__init__()
        W, N, F = cfg.dit_width, cfg.dit_tokens, cfg.context_frames
        self.N = N
        self.cdit = CDiT(obs_dim // N, N, W, cfg.dit_depth, cfg.dit_heads)
        self.frame = nn.Parameter(torch.zeros(F, 1, W))
        self.ctx_action = nn.Embedding(n_actions + 1, W)  # index n_actions: no action (padding)
        self.ctx_reset = nn.Embedding(2, W)
        self.cond_action = nn.Embedding(n_actions, W)
        nn.init.normal_(self.frame, std=0.02)

    def forward(self, x_tau, tau, win_s, win_a, win_r, action):
        """x_tau [B, O], tau [B], window (s [B, F, O], a [B, F], reset [B, F]), a_t [B] ->
        eps_hat [B, O]."""
        B, F = win_s.shape[:2]
        tok = self.cdit.embed(win_s.unflatten(-1, (self.N, -1))) + self.cdit.pos  # [B, F, N, W]
        tok = tok + self.frame + (self.ctx_action(win_a.long())
                                  + self.ctx_reset(win_r.long()))[:, :, None]
        eps = self.cdit(x_tau.unflatten(-1, (self.N, -1)), tau, tok.flatten(1, 2),
                        self.cond_action(action.long()))
        return eps.flatten(-2)


# Sizes at each preset: parameter counts within 1.5x of L2World's at the CPU presets
# (docs/baselines.md, `l2world bench model`); the paper-scale presets keep CDiT-XL (the defaults)
# but for the tokens of an observation: a cart-pole state is one token, a 5 x 5 top-down window
# (75 values) 5 tokens of one window row each
_TINY = dict(dit_width=16, dit_depth=1, dit_heads=2, dit_tokens=1, sample_steps=2, ema_decay=0.5)
_MAZE_CPU = dict(dit_width=96, dit_depth=2, dit_heads=4, dit_tokens=8, sample_steps=10,
                 ema_decay=0.995)


@register("nwm")
class NWMWorldModel(CodecWorldModel):
    """Conditional diffusion over the next observation given a window of F frames."""

    Config = NWMConfig
    presets = {"cartpole": dict(dit_tokens=1),
               "cpu": dict(dit_width=36, dit_depth=2, dit_heads=4, dit_tokens=1, sample_steps=10,
                           ema_decay=0.99),
               "tiny": _TINY, "maze-paper": {}, "maze-cpu": _MAZE_CPU, "maze-tiny": {**_TINY, "dit_tokens": 4},
               "maze-raw-cpu": {**_MAZE_CPU, "dit_tokens": 5}}
    default_preset, baseline = "cartpole", True

    def __init__(self, cfg: NWMConfig, spec: DataSpec, chunk_size: int = 16):
        super().__init__(cfg, spec)
        O = self.codec.size
        if O % cfg.dit_tokens:
            raise ModelError(f"model.dit_tokens={cfg.dit_tokens} does not divide the "
                             f"observation size {O} of {spec.obs_key}")
        self.net = Denoiser(cfg, O, spec.n_actions)
        self.ema = copy.deepcopy(self.net).requires_grad_(False)
        self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        self.diffusion = Diffusion(cfg.diffusion_steps)

    def ema_decay_now(self) -> float:
        """min(ema_decay, (1 + n) / (10 + n)) after n updates: the usual EMA warm-up, so that
        a short (CPU) run's EMA is not dominated by the initial weights."""
        n = int(self.ema_updates)
        return min(self.cfg.ema_decay, (1 + n) / (10 + n))

    @torch.no_grad()
    def _update_ema(self) -> None:
        d = self.ema_decay_now()
        for e, p in zip(self.ema.parameters(), self.net.parameters()):
            e.mul_(d).add_(p.detach(), alpha=1 - d)
        self.ema_updates += 1

    def _inputs(self, x: dict):
        """(o_t in model units, a_t, reset_t) of x {key: [B, (T,) ...]}."""
        return (self.codec.observation(x), x[self.spec.action_key],
                self.flag(x, self.spec.reset_key))

    def _start(self, s, a, r):
        """The window before the first step [B, F, ...]: o_0 repeated, no actions, no resets."""
        F = self.cfg.context_frames
        pad = torch.full((len(a), F), self.spec.n_actions, dtype=a.dtype, device=a.device)
        return (s[:, None].expand(-1, F, *s.shape[1:]), pad,
                torch.zeros((len(r), F), dtype=r.dtype, device=r.device))

    def loss(self, batch: dict, state):
        """batch [B, L+1, ...] -> (mean over B x L of the DDPM loss of o_{t+1} given the window
        ending at t, logs, the window after the L inputs)."""
        if self.training and state is None:
            self._update_ema()
        s, a, r = self._inputs(batch)
        B, T1, O = s.shape
        F, L = self.cfg.context_frames, T1 - 1
        win = state or self._start(s[:, 0], a[:, 0], r[:, 0])
        seqs = [torch.cat([w[:, 1:], v[:, :L]], 1) for w, v in zip(win, (s, a, r))]
        # window ending at t, for t < L: [B, L, F, ...]
        ws, wa, wr = (v.unfold(1, F, 1).movedim(-1, 2) for v in seqs)
        x0 = s[:, 1:].reshape(B * L, O)
        tau = torch.randint(0, self.cfg.diffusion_steps, (B * L,), device=s.device)
        eps = torch.randn_like(x0)
        pred = self.net(self.diffusion.noised(x0, tau, eps), tau, ws.flatten(0, 1),
                        wa.flatten(0, 1), wr.flatten(0, 1), a[:, :L].flatten())
        per = ((pred - eps) ** 2).mean(-1).view(B, L)
        per = per * ~self.flag(batch, self.spec.terminated_key)[:, :-1]
        return per.sum() / per.numel(), {}, tuple(v[:, -F:] for v in seqs)

    @torch.no_grad()
    def step(self, x: dict, state=None):
        """x_t -> (o_hat_{t+1} in model units [B, O], window ending at t)."""
        s, a, r = self._inputs(x)
        win = state or self._start(s, a, r)
        win = tuple(torch.cat([w[:, 1:], v[:, None]], 1) for w, v in zip(win, (s, a, r)))
        gen = torch.Generator().manual_seed(self.cfg.sample_seed)
        noise = torch.randn(s.shape, generator=gen).to(s.device)
        pred = self.diffusion.ddim(lambda xt, tau: self.ema(xt, tau, *win, a), noise,
                                   self.cfg.sample_steps, self.cfg.x0_clip)
        return pred, win

    def memory_features(self, state) -> dict[int, torch.Tensor]:
        """{1: the window's observations flattened [B, F * O]}: all the model keeps of the
        past (for ``diagnose memory-map``, where it should separate mazes no better than the
        last 4 frames do)."""
        return {1: state[0].flatten(1)}
