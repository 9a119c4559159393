"""The networks of DreamerV3's RSSM (Hafner et al. 2023, "Mastering diverse domains through
world models", sec. 2 and appendix), written for ``models/dreamer.py``.

Shapes: B batch, D = ``deter`` (h_t), G = ``blocks``, S = ``stoch`` latents of C = ``classes``
each (z_t one-hot [B, S, C]), E = ``hidden``.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def symlog(x: torch.Tensor) -> torch.Tensor:
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: torch.Tensor) -> torch.Tensor:
    return torch.sign(x) * torch.expm1(x.abs())


def dense(din: int, dout: int) -> nn.Sequential:
    """Linear -> LayerNorm -> SiLU, DreamerV3's hidden layer."""
    return nn.Sequential(nn.Linear(din, dout, bias=False), nn.LayerNorm(dout), nn.SiLU())


def mlp(din: int, width: int, layers: int, dout: int) -> nn.Sequential:
    """``layers`` hidden layers of ``width`` then a linear output layer."""
    mods = [dense(din if i == 0 else width, width) for i in range(layers)]
    return nn.Sequential(*mods, nn.Linear(width if layers else din, dout))


class BlockLinear(nn.Module):
    """Block-diagonal linear layer: [B, G, I] -> [B, G, O], one I x O matrix per block."""

    def __init__(self, din: int, dout: int, blocks: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(blocks, din, dout))
        self.bias = nn.Parameter(torch.zeros(blocks, dout))
        nn.init.uniform_(self.weight, -1 / math.sqrt(din), 1 / math.sqrt(din))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.einsum("bgi,gio->bgo", x, self.weight) + self.bias


class BlockGRU(nn.Module):
    """h_{t+1} = GRU(h_t, z_t, a_t) with block-diagonal recurrent weights and LayerNorm
    (DreamerV3 ``RSSM._core``): each input gets its own dense layer, every block sees all of
    them plus its own slice of h, one block-linear hidden layer, then block-linear gates;
    the update gate is biased by -1 (sigmoid(u - 1)), so h starts out mostly kept."""

    def __init__(self, deter: int, stoch_flat: int, action_dim: int, hidden: int, blocks: int):
        super().__init__()
        self.G = blocks
        self.inp = nn.ModuleList([dense(deter, hidden), dense(stoch_flat, hidden),
                                  dense(action_dim, hidden)])
        self.hid = BlockLinear(deter // blocks + 3 * hidden, deter // blocks, blocks)
        self.norm = nn.LayerNorm(deter)
        self.gates = BlockLinear(deter // blocks, 3 * deter // blocks, blocks)

    def forward(self, h: torch.Tensor, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """h [B, D], z [B, S*C], a [B, A] -> h' [B, D]."""
        B, G = h.shape[0], self.G
        a = a / a.abs().clamp(min=1).detach()
        x = torch.cat([f(v) for f, v in zip(self.inp, (h, z, a))], -1)
        x = torch.cat([h.view(B, G, -1), x[:, None].expand(B, G, x.shape[-1])], -1)
        x = F.silu(self.norm(self.hid(x).reshape(B, -1)))
        reset, cand, update = self.gates(x.view(B, G, -1)).chunk(3, -1)
        reset, update = torch.sigmoid(reset), torch.sigmoid(update - 1)
        cand = torch.tanh(reset * cand)
        return (update * cand + (1 - update) * h.view(B, G, -1)).reshape(B, -1)


def unimix_logits(logits: torch.Tensor, unimix: float) -> torch.Tensor:
    """log of (1 - u) softmax(logits) + u / C over the last axis (DreamerV3's 1 % unimix keeps
    every class probability >= u / C, so the KL stays finite and gradients never vanish)."""
    probs = torch.softmax(logits, -1)
    return torch.log((1 - unimix) * probs + unimix / logits.shape[-1])


def sample_st(logits: torch.Tensor) -> torch.Tensor:
    """One-hot sample of each categorical [..., S, C] with straight-through gradients
    (the sample in the forward pass, d probs in the backward pass)."""
    probs = torch.softmax(logits, -1)
    u = torch.rand_like(probs).clamp(1e-20, 1.0)
    idx = (logits - torch.log(-torch.log(u))).argmax(-1)  # Gumbel-max: a draw from probs
    onehot = F.one_hot(idx, logits.shape[-1]).to(probs.dtype)
    return onehot + probs - probs.detach()


def mode(logits: torch.Tensor) -> torch.Tensor:
    return F.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)


def categorical_kl(p_logits: torch.Tensor, q_logits: torch.Tensor) -> torch.Tensor:
    """KL(p || q) of S categoricals [..., S, C] (log-normalised logits), summed over S: [...]."""
    lp, lq = torch.log_softmax(p_logits, -1), torch.log_softmax(q_logits, -1)
    return (lp.exp() * (lp - lq)).sum((-2, -1))


def kl_balance(post: torch.Tensor, prior: torch.Tensor, free: float, dyn: float, rep: float
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """DreamerV3's KL balancing: (loss, dyn KL, rep KL), each [...] from logits [..., S, C].

    dyn = KL(sg(q) || p) trains the prior, rep = KL(q || sg(p)) the representation; each is
    clipped below at ``free`` nats (free bits: no gradient once the KL is under it)."""
    dyn_kl = categorical_kl(post.detach(), prior)
    rep_kl = categorical_kl(post, prior.detach())
    loss = dyn * dyn_kl.clamp(min=free) + rep * rep_kl.clamp(min=free)
    return loss, dyn_kl, rep_kl
