"""Streaming, forked k-step evaluation through the world-model protocol (issue 9, sec. 1).

Each trajectory's context is streamed once through ``model.step`` (batched over trajectories,
constant memory). After the step that has seen o_1..o_T (context length T), for every T in
``contexts``, the state is copied (``copy_state``) and rolled out: the prediction of o_{T+j} is
fed back as the next input through ``model.as_input`` with the true action a_{T+j}, so

    k = 1: o_hat_{T+1} = the stream's own prediction
    k > 1: o_hat_{T+k} from o_1..o_T, a_1..a_{T+k-1} and the model's o_hat_{T+1..T+k-1}

The stream never sees the fork and the prefix is never recomputed: the cost is one stream plus
(k_max - 1) steps per T. Metrics come from ``model.errors(o_hat_{T+k}, x_T, x_{T+k})``: the
last *observed* step x_T is the context (so ``psnr_copy_last`` at horizon k copies o_T, the
baseline a k-step prediction must beat). ``naive_rollouts`` is the reference: every prefix
re-run from a fresh state (``tests/eval/test_rollout.py`` checks that both agree).

A k-step target is valid only when no episode ended between o_T and o_{T+k}: ``mask_invalid``
takes this from the stream's own one-step errors (NaN where a step has no successor).
"""

from __future__ import annotations

import numpy as np
import torch

from l2world.models.base import WorldModel, copy_state


def at(x: dict, t) -> dict:
    """Step t of trajectories x {key: [N, L, ...]} -> {key: [N, ...]}."""
    return {k: v[:, t] for k, v in x.items()}


def length(x: dict) -> int:
    return next(iter(x.values())).shape[1]


def _np(errs: dict) -> dict[str, np.ndarray]:
    return {k: v.float().cpu().numpy().astype(np.float64) for k, v in errs.items()}


def _fork(model: WorldModel, x: dict, T: int, pred, state, horizons) -> dict[int, dict]:
    """{k: errors of o_hat_{T+k}} for the horizons that fit the trajectory (k >= 2), from the
    state after o_1..o_T and its prediction ``pred`` of o_{T+1}; ``state`` is not modified."""
    L, out = length(x), {}
    last = at(x, T - 1)
    ks = [k for k in horizons if 2 <= k <= L - T]
    p, s = pred, None
    for j in range(2, max(ks, default=1) + 1):
        s = copy_state(state) if s is None else s
        p, s = model.step(model.as_input(p, at(x, T + j - 2)), s)
        if j in ks:
            out[j] = _np(model.errors(p, last, at(x, T + j - 1)))
    return out


def _grid(stream: dict, forks: dict, contexts, horizons, n: int) -> dict[str, np.ndarray]:
    """{metric: [N, C, K]} of forked errors (k = 1 from the stream), NaN where k does not fit."""
    out = {}
    for m, v in stream.items():
        g = np.full((n, len(contexts), len(horizons)), np.nan)
        for c, T in enumerate(contexts):
            for i, k in enumerate(horizons):
                if k == 1 and T <= v.shape[1]:
                    g[:, c, i] = v[:, T - 1]
                elif (T, k) in forks:
                    g[:, c, i] = forks[T, k][m]
        out[m] = g
    return out


@torch.no_grad()
def stream_rollouts(model: WorldModel, x: dict, contexts=(), horizons=(1,)
                    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Trajectories x {key: [N, L, ...]} -> (stream {metric: [N, L-1]}: the one-step error of
    o_{t+1} from o_1..o_t at column t-1; forked {metric: [N, C, K]}: the error of o_hat_{T+k}
    for T in contexts, k in horizons, NaN where T + k > L). Forked errors are not yet masked
    for episode ends (``mask_invalid``)."""
    L, stream, forks = length(x), {}, {}
    want = {T for T in contexts if T < L}
    state = None
    for t in range(L - 1):
        pred, state = model.step(at(x, t), state)
        for k, v in model.errors(pred, at(x, t), at(x, t + 1)).items():
            stream.setdefault(k, []).append(v.float().cpu())
        if t + 1 in want and max(horizons) > 1:
            for k, e in _fork(model, x, t + 1, pred, state, horizons).items():
                forks[t + 1, k] = e
    stream = {k: torch.stack(v, 1).numpy().astype(np.float64) for k, v in stream.items()}
    n = next(iter(x.values())).shape[0]
    return stream, _grid(stream, forks, contexts, horizons, n)


@torch.no_grad()
def naive_rollouts(model: WorldModel, x: dict, contexts=(), horizons=(1,)
                   ) -> dict[str, np.ndarray]:
    """The reference of ``stream_rollouts``' forked errors: for every T, a fresh state fed
    o_1..o_T, then k - 1 steps fed back, separately for every k. Cost O(sum T * K)."""
    L, n, out = length(x), next(iter(x.values())).shape[0], {}
    for c, T in enumerate(contexts):
        for i, k in enumerate(horizons):
            if T + k > L:
                continue
            state = None
            for t in range(T):
                pred, state = model.step(at(x, t), state)
            for j in range(2, k + 1):
                pred, state = model.step(model.as_input(pred, at(x, T + j - 2)), state)
            for m, v in _np(model.errors(pred, at(x, T - 1), at(x, T + k - 1))).items():
                out.setdefault(m, np.full((n, len(contexts), len(horizons)), np.nan))[:, c, i] = v
    return out


def mask_invalid(forked: dict, stream: dict, contexts, horizons) -> dict[str, np.ndarray]:
    """Forked errors with NaN where an episode ended between o_T and o_{T+k}: some one-step
    stream error of the steps T..T+k-1 is NaN (per metric)."""
    out = {}
    for m, g in forked.items():
        bad = np.cumsum(~np.isfinite(stream[m]), axis=1)  # [N, L-1]: bad steps among 1..t
        bad = np.concatenate([np.zeros((len(bad), 1)), bad], 1)  # bad[:, t]: among steps < t
        g = g.copy()
        for c, T in enumerate(contexts):
            for i, k in enumerate(horizons):
                if T + k - 1 < bad.shape[1]:
                    crossed = bad[:, T + k - 1] - bad[:, T - 1] > 0
                    g[crossed, c, i] = np.nan
        out[m] = g
    return out
