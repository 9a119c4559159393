"""The DreamerV3 world model with the policy removed (``--model dreamer``; paper Sec. 4.2 and
appendix B.3: "we remove the policy components and train only the world-model module").

An RSSM (``models/rssm.py``) over the same observations as L2World (``models/codec.py``):

    x_t = [symlog(z_t), reset_t] (raw)  or  s_t (VAE latent)
    e_t = enc(x_t)                                       MLP
    z_t ~ q(z_t | h_t, e_t)                              posterior, S categoricals of C classes
    h_{t+1} = GRU(h_t, z_t, a_t)                          block GRU with LayerNorm
    z_hat_{t+1} ~ p(z_{t+1} | h_{t+1})                   prior
    y_t = dec(h_t, z_t)                                  reconstruction of symlog(z_t) or s_t
    L = sum_dims (y_t - target_t)^2 + 0.5 max(1, KL[sg(q) || p]) + 0.1 max(1, KL[q || sg(p)])

with 1 % unimix on every categorical and straight-through samples (DreamerV3 paper; its
current code weighs the dynamics term 1.0 and uses RMSNorm, the paper 0.5 and LayerNorm, which
issue 10 asks for). The loss at
position t (target o_{t+1}) is the reconstruction and KL of step t+1; KL terms whose step
starts a new episode (the action at t ended the old one) are left out, as the prior cannot know
the reset state.

Prediction of o_{t+1} (``step``): observe o_t with the posterior, step the GRU with a_t, decode
the prior's mode. k-step rollouts step the prior with the true actions from there: ``as_input``
marks the input so that ``step`` takes the prior's z_hat (kept in the state) instead of
encoding the fed-back prediction. Evaluation uses modes (argmax), so it is deterministic.

paper/DreamerV3: CNN encoder and decoder on pixels; here: MLPs on the VAE latent, because every
model of the comparison then sees the same latent store and is scored through the same frozen
decoder (docs/baselines.md). DreamerV3: the state resets at episode starts; here: the reset
flag is an input and the state runs on, as for L2World, because the environment persists across
the episodes of a trajectory and the comparison is about using that context. DreamerV3: LaProp
with its own schedule; here: our trainer's AdamW, the same for every model.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from l2world.data.spec import DataSpec
from l2world.models.base import ModelError, register
from l2world.models.codec import CodecWorldModel
from l2world.models.rssm import (BlockGRU, kl_balance, mlp, mode, sample_st, symexp, symlog,
                                 unimix_logits)


@dataclass(frozen=True, kw_only=True)
class DreamerConfig:
    # DreamerV3's "size50m" RSSM (its configs.yaml): deter 4096, hidden 512, 32 x 32 latents
    deter: int = 4096  # D, deterministic state h_t
    hidden: int = 512  # E, width of every MLP layer
    stoch: int = 32  # S, categorical latents in z_t
    classes: int = 32  # C, classes per latent
    blocks: int = 8  # G, GRU blocks (block-diagonal recurrent weights)
    mlp_layers: int = 3  # hidden layers of the encoder and the decoder
    unimix: float = 0.01  # uniform mixture on every categorical
    free_nats: float = 1.0  # KL terms are clipped below at this many nats
    kl_dyn: float = 0.5  # weight of KL(sg(q) || p), trains the prior
    kl_rep: float = 0.1  # weight of KL(q || sg(p)), trains the representation

    def __post_init__(self):
        for k in ("deter", "hidden", "stoch", "classes", "blocks"):
            if getattr(self, k) < 1:
                raise ModelError(f"model.{k} must be >= 1, got {getattr(self, k)}")
        if self.deter % self.blocks:
            raise ModelError(f"model.deter={self.deter} must be divisible by "
                             f"model.blocks={self.blocks}")
        if self.mlp_layers < 0:
            raise ModelError(f"model.mlp_layers must be >= 0, got {self.mlp_layers}")
        if not 0 <= self.unimix < 1:
            raise ModelError(f"model.unimix must be in [0, 1), got {self.unimix}")
        for k in ("free_nats", "kl_dyn", "kl_rep"):
            if getattr(self, k) < 0:
                raise ModelError(f"model.{k} must be >= 0, got {getattr(self, k)}")


# Sizes at each preset: parameter counts within 1.5x of L2World's at the CPU presets
# (docs/baselines.md, `l2world bench model`); the paper-scale presets keep size50m (the defaults)
_TINY = dict(deter=32, hidden=16, stoch=4, classes=4, blocks=2, mlp_layers=1)
_MAZE_CPU = dict(deter=256, hidden=128, stoch=16, classes=16, blocks=4, mlp_layers=2)


@register("dreamer")
class DreamerWorldModel(CodecWorldModel):
    """RSSM world model (no actor, critic or reward head) on raw vectors or VAE latents."""

    Config = DreamerConfig
    presets = {"cartpole": {},
               "cpu": dict(deter=112, hidden=56, stoch=8, classes=8, blocks=4, mlp_layers=2),
               "tiny": _TINY, "maze-paper": {}, "maze-cpu": _MAZE_CPU, "maze-tiny": _TINY,
               "maze-raw-cpu": _MAZE_CPU}
    default_preset, baseline = "cartpole", True

    def __init__(self, cfg: DreamerConfig, spec: DataSpec, chunk_size: int = 16):
        super().__init__(cfg, spec)
        O = self.codec.size
        D, E, S, C = cfg.deter, cfg.hidden, cfg.stoch, cfg.classes
        self.enc = mlp(O + (0 if self.codec.latent else 1), E, cfg.mlp_layers, E)
        self.gru = BlockGRU(D, S * C, spec.n_actions, E, cfg.blocks)
        self.prior_net = mlp(D, E, 2, S * C)  # DreamerV3: imglayers 2
        self.post_net = mlp(D + E, E, 1, S * C)  # obslayers 1
        self.dec = mlp(D + S * C, E, cfg.mlp_layers, O)

    def init_state(self, batch_size: int, device=None):
        """(h [B, D], z_hat [B, S, C]): the GRU state before o_t, and the prior's mode at t."""
        cfg = self.cfg
        return (torch.zeros(batch_size, cfg.deter, device=device),
                torch.zeros(batch_size, cfg.stoch, cfg.classes, device=device))

    def _logits(self, net: nn.Module, x: torch.Tensor) -> torch.Tensor:
        out = net(x).unflatten(-1, (self.cfg.stoch, self.cfg.classes))
        return unimix_logits(out, self.cfg.unimix)

    def _inputs(self, x: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """x {key: [B, (T,) ...]} -> (encoder input [B, (T,) O(+1)], reconstruction target)."""
        z = self.codec.observation(x)
        if self.codec.latent:
            return z, z
        target = symlog(z)
        return torch.cat([target, self.flag(x, self.spec.reset_key)[..., None].float()], -1), target

    def _action(self, a: torch.Tensor) -> torch.Tensor:
        return F.one_hot(a.long(), self.spec.n_actions).float()

    def _decode(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.dec(torch.cat([h, z.flatten(-2)], -1))

    def loss(self, batch: dict, state):
        """batch [B, L+1, ...] -> (mean over B x L of reconstruction + balanced KL, logs, state
        (h_L, prior mode at L)). The GRU runs step by step (its input z_t is a sample)."""
        inp, target = self._inputs(batch)
        act = self._action(batch[self.spec.action_key])
        B, T1 = inp.shape[:2]
        h = (state or self.init_state(B, inp.device))[0]
        emb = self.enc(inp)
        hs, zs, posts = [], [], []
        for t in range(T1):
            post = self._logits(self.post_net, torch.cat([h, emb[:, t]], -1))
            z = sample_st(post)
            if t > 0:
                hs.append(h)
                zs.append(z)
                posts.append(post)
            if t < T1 - 1:
                h = self.gru(h, z.flatten(-2), act[:, t])
        hs, zs, posts = torch.stack(hs, 1), torch.stack(zs, 1), torch.stack(posts, 1)
        priors = self._logits(self.prior_net, hs)  # p(z_{t+1} | h_{t+1}) for t < L
        cfg = self.cfg
        kl, dyn_kl, rep_kl = kl_balance(posts, priors, cfg.free_nats, cfg.kl_dyn, cfg.kl_rep)
        recon = ((self._decode(hs, zs) - target[:, 1:]) ** 2).sum(-1)
        keep = ~self.flag(batch, self.spec.terminated_key)[:, :-1]
        per = recon + kl * keep
        logs = {"recon": float(recon.detach().mean()), "kl_dyn": float(dyn_kl.detach().mean()),
                "kl_rep": float(rep_kl.detach().mean())}
        return per.sum() / per.numel(), logs, (h, mode(priors[:, -1]))

    @torch.no_grad()
    def step(self, x: dict, state=None):
        """x_t {obs / frames / latent [B, ...], action [B], reset [B]} -> (o_hat_{t+1} in model
        units [B, O], state (h_{t+1}, prior mode at t+1)). An input from ``as_input`` (key
        "prior") takes z_t from the state's prior instead of the posterior."""
        B = x[self.spec.action_key].shape[0]
        h, z_hat = state or self.init_state(B, x[self.spec.action_key].device)
        if "prior" in x:
            z = z_hat
        else:
            inp, _ = self._inputs(x)
            z = mode(self._logits(self.post_net, torch.cat([h, self.enc(inp)], -1)))
        h = self.gru(h, z.flatten(-2), self._action(x[self.spec.action_key]))
        z_hat = mode(self._logits(self.prior_net, h))
        y = self._decode(h, z_hat)
        return (y if self.codec.latent else symexp(y)), (h, z_hat)

    def memory_features(self, state) -> dict[int, torch.Tensor]:
        """{1: the GRU's deterministic state h [B, D]}: the RSSM's only memory of the past
        (the stochastic latent is re-drawn from h at every step)."""
        return {1: state[0]}

    def as_input(self, pred, x_true: dict) -> dict:
        """The true action of t+1 and the decoded prediction (for a model that reads it); the
        "prior" mark makes ``step`` continue from the prior's latent, not from re-encoding."""
        x = self.codec.feedback(pred, x_true)
        return {**x, "prior": torch.ones_like(x[self.spec.action_key], dtype=torch.bool)}
