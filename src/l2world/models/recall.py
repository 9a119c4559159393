"""The recall head: a copy path from what followed an earlier, matching step (``recall_head``,
a lever of ``l2world-raw``; issue 18, docs/model.md "Recall levers").

Neither GSA nor a learned attention layer learns, at this project's CPU budgets, to look up what
followed an earlier visit (docs/results.md, "Maze memory: the ladder"): the literature's
induction heads emerge after 1e9 tokens (shared notes), 2-3 orders above a CPU run. The recall
head builds that lookup in, as hard-wired n-gram heads do (Akyurek et al., ICML 2024), and
leaves what to trust to training:

    x_t   = [z_t, alpha * onehot(a_t)]                       the step's content (z: normalised o)
    q_t   = P x_t,   k_s = P x_{s-1},   v_s = z_s            key: the step before s; value: o_s
    l_ts  = -beta * |q_t - k_s|^2  (s <= t, every earlier step of the context)
    l_t0  = -beta * tau                                      "no match": keep the base prediction
    p     = softmax([l_t0, l_t1, ..., l_tt])
    z_hat_{t+1} = p_0 * base_t + sum_s p_s v_s

So the query (o_t, a_t) finds the steps s whose previous step (o_{s-1}, a_{s-1}) is like it and
reads o_s, what followed that earlier visit; where nothing in the context is closer than tau,
the base model's prediction (the sequence model's) stands. P starts as the identity, beta and
tau as ``RecallHead.__init__`` says, all trained. It is the recall learner of
``eval.references`` made soft and differentiable, inside the model: exact at beta -> inf.

Its state is the cache of every earlier step's key and value and the last step's content, so
it grows with the context as an attention layer's does; the training form (one segment,
continued from a carried cache: block recurrence) and the step form give the same output.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from l2world.models.base import ModelError


class RecallHead(nn.Module):
    """(z [B, T, O], action [B, T], base [B, T, O], state) -> (z_hat [B, T, O], state);
    state (k [B, S, R], v [B, S, O], x_last [B, 1, R0]) or None (an empty context)."""

    def __init__(self, obs_dim: int, n_actions: int, beta: float = 5.0, tau: float = 1.0,
                 action_scale: float = 3.0):
        super().__init__()
        if beta <= 0 or tau <= 0:
            raise ModelError(f"recall head: beta and tau must be > 0, got {beta}, {tau}")
        self.n_actions, self.action_scale = n_actions, action_scale
        dim = obs_dim + n_actions
        self.proj = nn.Linear(dim, dim, bias=False)  # P
        with torch.no_grad():
            self.proj.weight.copy_(torch.eye(dim))
        self.log_beta = nn.Parameter(torch.tensor(math.log(beta)))
        self.log_tau = nn.Parameter(torch.tensor(math.log(tau)))

    def content(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """x_t = [z_t, alpha * onehot(a_t)] [B, T, O + A]."""
        a = F.one_hot(action.long(), self.n_actions).to(z.dtype) * self.action_scale
        return torch.cat([z, a], -1)

    def init_state(self, batch_size: int, device=None, dtype=torch.float32):
        dim = self.proj.in_features
        k = torch.zeros(batch_size, 0, dim, device=device, dtype=dtype)
        v = torch.zeros(batch_size, 0, dim - self.n_actions, device=device, dtype=dtype)
        return (k, v, torch.zeros(batch_size, 0, dim, device=device, dtype=dtype))

    def forward(self, z, action, base, state=None, probs: bool = False):
        """The module docstring's z_hat for the T steps of z, continuing ``state`` (the earlier
        steps of the context); with ``probs`` also p [B, T, 1 + S + T] (column 0: no match;
        then the cache's keys, then this segment's, -inf-masked where not yet visible)."""
        B, T, _ = z.shape
        if state is None:
            state = self.init_state(B, z.device, z.dtype)
        k_cache, v_cache, x_last = state
        x = self.content(z, action)
        prev = torch.cat([x_last.to(x.dtype), x[:, :-1]], 1)  # x_{s-1} for s of this segment
        first = prev.shape[1] - (T - 1)  # 1: x_last held the step before; 0: the context starts
        k_new = self.proj(prev)
        v_new = z[:, T - prev.shape[1]:]
        k = torch.cat([k_cache.to(x.dtype), k_new], 1)  # [B, S + T', R]
        v = torch.cat([v_cache.to(x.dtype), v_new], 1)
        q = self.proj(x)
        beta = self.log_beta.exp()
        dist = (q * q).sum(-1, keepdim=True) - 2 * q @ k.mT + (k * k).sum(-1)[:, None]
        # key j of this segment is for s = j + 1 - first (0-based in the segment): visible to
        # query t when s <= t
        S, Tn = k_cache.shape[1], k_new.shape[1]
        seen = torch.arange(Tn, device=z.device)[None] + 1 - first <= torch.arange(
            T, device=z.device)[:, None]  # [T, T']
        visible = torch.cat([torch.ones(T, S, dtype=torch.bool, device=z.device), seen], 1)
        logits = (-beta * dist).masked_fill(~visible, float("-inf"))
        null = (-beta * self.log_tau.exp()).expand(B, T, 1).to(logits.dtype)
        p = torch.cat([null, logits], -1).softmax(-1)
        out = p[..., :1] * base + p[..., 1:] @ v
        new_state = (k, v, x[:, -1:])
        return (out, new_state, p) if probs else (out, new_state)
