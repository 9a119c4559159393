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
re-run from a fresh state (``tests/eval/test_rollout.py`` checks that both agree). ``Stream``
is the same pass fed in time chunks with the state carried (``evaluate`` under a byte budget,
``eval.memory``).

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


def _fork(model: WorldModel, x: dict, t0: int, L: int, T: int, pred, state, horizons
          ) -> dict[int, dict]:
    """{k: errors of o_hat_{T+k}} for the horizons that fit the trajectory of L steps (k >= 2),
    from the state after o_1..o_T and its prediction ``pred`` of o_{T+1}; x holds the steps
    from t0 on; ``state`` is not modified."""
    out = {}
    last = at(x, T - 1 - t0)
    ks = [k for k in horizons if 2 <= k <= L - T]
    p, s = pred, None
    for j in range(2, max(ks, default=1) + 1):
        s = copy_state(state) if s is None else s
        p, s = model.step(model.as_input(p, at(x, T + j - 2 - t0)), s)
        if j in ks:
            out[j] = _np(model.errors(p, last, at(x, T + j - 1 - t0)))
    return out


class Stream:
    """The recurrent pass of ``stream_rollouts`` fed in time chunks, in order: the state, the
    forked errors and the count of invalid one-step errors (for ``mask_invalid``'s episode-end
    mask) are carried from chunk to chunk, so no trajectory has to be in memory whole."""

    def __init__(self, model: WorldModel, n: int, L: int, contexts=(), horizons=(1,)):
        self.model, self.n, self.L = model, n, L
        self.contexts, self.horizons = tuple(contexts), tuple(horizons)
        self.want = {T for T in contexts if T < L}
        self.state = None
        self.forks: dict[tuple[int, int], dict] = {}  # (T, k): {metric: [N]}
        # mask_invalid compares bad[:, j], the invalid one-step errors among steps < j, at
        # j = T - 1 and T + k - 1: only those columns are kept
        self.marks = {j for T in contexts for k in horizons for j in (T - 1, T + k - 1)
                      if T + k - 1 < L}
        self.bad: dict[str, np.ndarray] = {}
        self.snap: dict[int, dict[str, np.ndarray]] = {}

    @property
    def lookahead(self) -> int:
        """Steps after a chunk's last predicted step that ``feed`` reads (forks)."""
        return max(self.horizons)

    @torch.no_grad()
    def feed(self, x: dict, t0: int, a: int, e: int) -> dict[str, np.ndarray]:
        """Steps t in [a, e) (the one-step predictions of o_{t+1}), from x {key: [N, S, ...]}
        holding the steps [t0, t0 + S) with t0 <= a and t0 + S >= min(L, e + lookahead)
        -> {metric: [N, e - a]}, the stream's errors of those steps."""
        model, cols = self.model, {}
        for t in range(a, e):
            pred, self.state = model.step(at(x, t - t0), self.state)
            for k, v in model.errors(pred, at(x, t - t0), at(x, t + 1 - t0)).items():
                cols.setdefault(k, []).append(v.float().cpu())
            if t + 1 in self.want and max(self.horizons) > 1:
                for k, err in _fork(model, x, t0, self.L, t + 1, pred, self.state,
                                    self.horizons).items():
                    self.forks[t + 1, k] = err
        out = {k: torch.stack(v, 1).numpy().astype(np.float64) for k, v in cols.items()}
        self._count(out, a, e)
        if 1 in self.horizons:
            for T in self.contexts:
                if a < T <= e:
                    self.forks[T, 1] = {m: v[:, T - 1 - a] for m, v in out.items()}
        return out

    def _count(self, out: dict, a: int, e: int) -> None:
        for m, v in out.items():
            bad = self.bad.setdefault(m, np.zeros(self.n, np.int64))
            cum = np.concatenate([np.zeros((self.n, 1), np.int64),
                                  np.cumsum(~np.isfinite(v), axis=1)], 1)  # [N, e - a + 1]
            for j in self.marks:
                if a <= j <= e:
                    self.snap.setdefault(j, {})[m] = bad + cum[:, j - a]
            self.bad[m] = bad + cum[:, -1]

    def forked(self, masked: bool = False) -> dict[str, np.ndarray]:
        """{metric: [N, C, K]} of the forked errors (k = 1 from the stream), NaN where T + k
        does not fit; ``masked``: also where an episode ended between o_T and o_{T+k}
        (``mask_invalid``). Call after the last step has been fed."""
        out = {}
        for m in self.bad:
            g = np.full((self.n, len(self.contexts), len(self.horizons)), np.nan)
            for c, T in enumerate(self.contexts):
                for i, k in enumerate(self.horizons):
                    if (T, k) in self.forks:
                        g[:, c, i] = self.forks[T, k][m]
                    if masked and T + k - 1 < self.L:
                        g[self.snap[T + k - 1][m] - self.snap[T - 1][m] > 0, c, i] = np.nan
            out[m] = g
        return out


@torch.no_grad()
def stream_rollouts(model: WorldModel, x: dict, contexts=(), horizons=(1,)
                    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Trajectories x {key: [N, L, ...]} -> (stream {metric: [N, L-1]}: the one-step error of
    o_{t+1} from o_1..o_t at column t-1; forked {metric: [N, C, K]}: the error of o_hat_{T+k}
    for T in contexts, k in horizons, NaN where T + k > L). Forked errors are not yet masked
    for episode ends (``mask_invalid``, or ``Stream.forked(masked=True)``)."""
    L, n = length(x), next(iter(x.values())).shape[0]
    s = Stream(model, n, L, contexts, horizons)
    stream = s.feed(x, 0, 0, L - 1)
    return stream, s.forked()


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
