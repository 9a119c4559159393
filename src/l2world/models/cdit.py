"""The conditional diffusion transformer of NWM (Bar et al. 2025, "Navigation World Models",
sec. 3.2: CDiT) and its diffusion schedule, written for ``models/nwm.py``.

A CDiT block: the target frame's (noised) tokens attend to each other, then cross-attend to the
context frames' tokens, then an MLP; each of the three is modulated by adaLN-Zero from the
conditioning vector c (diffusion time + action). The context tokens are not updated by the
blocks (CDiT's saving over a DiT on all frames: attention cost linear in the context length).

Shapes: B batch, N target tokens, M = F * N context tokens (F frames), W = ``width``.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def modulate(x, shift, scale):
    return x * (1 + scale[:, None]) + shift[:, None]


class Attention(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.h = heads
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.out = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        """x [B, N, W] attends to ctx [B, M, W] -> [B, N, W]."""
        split = lambda t: t.unflatten(-1, (self.h, -1)).transpose(1, 2)  # noqa: E731
        k, v = self.kv(ctx).chunk(2, -1)
        o = F.scaled_dot_product_attention(split(self.q(x)), split(k), split(v))
        return self.out(o.transpose(1, 2).flatten(2))


class CDiTBlock(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.norms = nn.ModuleList([nn.LayerNorm(width, elementwise_affine=False)
                                    for _ in range(3)])
        self.self_attn = Attention(width, heads)
        self.cross_attn = Attention(width, heads)
        self.mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(approximate="tanh"),
                                 nn.Linear(4 * width, width))
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 9 * width))
        nn.init.zeros_(self.ada[1].weight)  # adaLN-Zero: every block starts as the identity
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """x [B, N, W], ctx [B, M, W] (already normalised), c [B, W] -> [B, N, W]."""
        m = self.ada(c).chunk(9, -1)
        h = modulate(self.norms[0](x), m[0], m[1])
        x = x + m[2][:, None] * self.self_attn(h, h)
        x = x + m[5][:, None] * self.cross_attn(modulate(self.norms[1](x), m[3], m[4]), ctx)
        return x + m[8][:, None] * self.mlp(modulate(self.norms[2](x), m[6], m[7]))


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of diffusion steps t [B] -> [B, dim] (DiT's)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000) * torch.arange(half, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], -1)
    return F.pad(emb, (0, dim % 2))


class CDiT(nn.Module):
    """eps_hat = CDiT(x_tau [B, N, P], tau [B], context [B, M, W], cond [B, W]); tokens of P
    values are embedded to W, the output is the predicted noise [B, N, P]."""

    def __init__(self, token_dim: int, n_tokens: int, width: int, depth: int, heads: int):
        super().__init__()
        self.embed = nn.Linear(token_dim, width)
        self.pos = nn.Parameter(torch.zeros(n_tokens, width))
        self.time = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))
        self.ctx_norm = nn.LayerNorm(width)
        self.blocks = nn.ModuleList([CDiTBlock(width, heads) for _ in range(depth)])
        self.final_norm = nn.LayerNorm(width, elementwise_affine=False)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.final = nn.Linear(width, token_dim)
        nn.init.normal_(self.pos, std=0.02)
        for lin in (self.final_ada[1], self.final):
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

    def forward(self, x, tau, ctx, cond):
        c = self.time(timestep_embedding(tau, self.pos.shape[1])) + cond
        h, ctx = self.embed(x) + self.pos, self.ctx_norm(ctx)
        for block in self.blocks:
            h = block(h, ctx, c)
        shift, scale = self.final_ada(c).chunk(2, -1)
        return self.final(modulate(self.final_norm(h), shift, scale))


class Diffusion:
    """DDPM with DiT's linear beta schedule (1e-4 .. 0.02 over ``steps``), epsilon prediction;
    DDIM (eta = 0) sampling over ``sample_steps`` evenly spaced steps."""

    def __init__(self, steps: int):
        self.steps = steps
        betas = torch.linspace(1e-4, 0.02, steps, dtype=torch.float64)
        self.abar = torch.cumprod(1 - betas, 0).float()  # alpha_bar_tau [steps]

    def noised(self, x0: torch.Tensor, tau: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        a = self.abar.to(x0.device)[tau].view(-1, *[1] * (x0.ndim - 1))
        return a.sqrt() * x0 + (1 - a).sqrt() * eps

    def ddim(self, eps_fn, noise: torch.Tensor, sample_steps: int, clip: float = 0.0
             ) -> torch.Tensor:
        """x_0 from x_T = ``noise`` by deterministic DDIM; eps_fn(x_tau, tau [B]) -> eps_hat.
        ``clip`` > 0 clamps every step's estimate of x_0 to [-clip, clip] (ADM/DiT's
        ``clip_denoised``; 1 / sqrt(abar) amplifies eps errors up to 156x at tau = 999)."""
        abar = self.abar.to(noise.device)
        taus = torch.linspace(self.steps - 1, 0, sample_steps).round().long().tolist()
        x = noise
        for i, tau in enumerate(taus):
            a = abar[tau]
            a_prev = abar[taus[i + 1]] if i + 1 < len(taus) else torch.ones_like(a)
            eps = eps_fn(x, torch.full((len(x),), tau, device=x.device, dtype=torch.long))
            x0 = (x - (1 - a).sqrt() * eps) / a.sqrt()
            if clip > 0:
                x0 = x0.clamp(-clip, clip)
            x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
        return x
