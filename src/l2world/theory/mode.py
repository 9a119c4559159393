"""Which mode is a trained model in? (issue 4, part 3; docs/theory-mode.md)

A small discrete sequence world model is trained on trajectories of a family's training envs E
and its in-context predictions are compared with the ideal learners of Theorem 1 on the SAME
trajectories and positions:

    token_t = Emb_s(s_t) + Emb_a(a_t)                                   [B, T, D]
              + Emb_ps(s_{t-1}) + Emb_pa(a_{t-1})   (token "transition"; a start symbol at t = 0)
    h       = SequenceModel(token)               [B, T, D]   (gated slot attention stack)
    logits  = Linear(h)                          [B, T, S]   predicts s_{t+1}

Token "transition" (the default) puts the transition that led to s_t into its token, so a single
attention layer can key a memory slot on (s_{t-1}, a_{t-1}) and store s_t, which is what
in-context counting needs; token "state-action" (Emb_s + Emb_a only) leaves the model to find a
previous-token circuit first, and at CPU budgets it never does (docs/theory-mode.md).

At position t the model's context is the past transitions (s_0, a_0, s_1) .. (s_{t-1}, a_{t-1},
s_t) plus the query (s_t, a_t); the ideal learners get the counts of the same t transitions.
The error is TV(p_hat(. | s_t, a_t, context), p_e0(. | s_t, a_t)), averaged over positions in
log bins of t, per env, then mean and 95% CI over envs.

Mode diagnosis: lambda in [0, 1] minimises, over the bins b of the env-mean curves,

    sum_b (model_b - (lambda * EL_b + (1 - lambda) * ER_b))^2        (linear space)

with ER = ER-bayes over the model's own training envs (the best predictor for the training
distribution) and EL = EL-bayes (the posterior mean under the family's prior, the best predictor
for a fresh env of the family; theory.learners.el_family). lambda = 0 is pure environment
recognition, 1 pure in-context learning. EL-counts (plain counts, uniform where a query is
unseen: the estimator Theorem 1 bounds) is reported too, but it is a poor learner at small t and
not the target a trained model converges to. lambda's CI is a bootstrap over envs (envs
resampled with replacement, curves and fit redone). Also reported: the RMS distance (over
bins) of the model curve to each ideal curve and to ``prior``, the context-free mean of the
training envs (a model that ignores context). The verdict (``verdict``) is "no ICL" where the
model is closer to the prior than to both ER-bayes and EL-bayes (lambda is a projection: a flat
curve at the prior gets lambda ~ 1 on seen envs), else the nearer of "ER" and "EL".

Training seeds: ``seeds`` models per |E| (``train_seed`` 0 .. seeds - 1: model init and batch
order; the family and the evaluation trajectories stay), aggregated over seeds in
``theory.mode_report``, which also writes the figures and the report.

Run directory (``save_run``/``load_run``): ``config.json`` (family, model and train configs,
loss curve), ``model.pt`` (state dict), both written atomically, and ``metrics.jsonl`` (the
loss of every step). While it trains it holds ``ckpt.pt`` instead of the first two (the one
training loop, ``train.loop``): a killed model resumes from its last checkpoint.

``run_mode`` is a list of stages (``mode_stages``, ``experiments.runner``): a training per
model, an evaluation per run (``results/<name>.csv.gz``, then its exact binned curves in
``curves/<name>.json``) and the summary; a rerun skips each stage whose output is complete.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from l2world.atomic import atomic_write
from l2world.config import ConfigError
from l2world.errors import L2WorldError
from l2world.models.sequence import SequenceConfig, SequenceModel
from l2world.theory.learners import el_counts, el_family, er_argmax, er_bayes
from l2world.theory.mdp import FamilySpec, base_tensor, make_family

IDEALS = ("ER-argmax", "ER-bayes", "EL-counts", "EL-bayes")
# context-free reference: the mean of the training envs, p_bar(. | s, a) (ER-bayes at t = 0)
REFERENCES = (*IDEALS, "prior")
CKPT_EVERY = 100  # training steps between checkpoints (a model trains for ~1000)


# ----------------------------------------------------------------------------- configs


@dataclass(frozen=True, kw_only=True)
class ModeConfig:
    """``l2world theory mode``: the family, the two training-set sizes, model, training, eval."""

    n_states: int = 4              # |S| (fully observed)
    n_actions: int = 2             # |A|
    diversity: float = 1.0         # w of the family (see theory.mdp)
    env_counts: tuple = (4, 1024)  # |E| of the models to train ("few" and "many")
    n_unseen: int = 8              # unseen envs for evaluation
    n_seen_eval: int = 8           # seen envs for evaluation (the first training envs)
    seed: int = 0
    d_model: int = 32              # D
    n_layers: int = 2
    n_heads: int = 4
    n_slots: int = 16
    token: str = "transition"      # "transition" or "state-action" (see TokenModel)
    steps: int = 1000              # AdamW steps
    batch_size: int = 32           # trajectories per step (each from a random training env)
    seq_len: int = 128             # T transitions per training/eval trajectory
    lr: float = 1e-2
    weight_decay: float = 0.01
    eval_trajectories: int = 16    # trajectories per evaluation env
    bootstrap: int = 1000          # bootstrap resamples of the lambda fit
    threads: int = 1               # torch CPU threads per training process
    workers: int = 2               # models trained at the same time (one process each)
    seeds: int = 1                 # training seeds per |E| (train_seed 0 .. seeds - 1)
    train_seed: int = 0            # of one model: its init and batch order (not the family)

    def __post_init__(self):
        object.__setattr__(self, "env_counts", tuple(int(e) for e in self.env_counts))
        for name in ("steps", "batch_size", "seq_len", "eval_trajectories", "n_seen_eval",
                     "bootstrap", "threads", "workers", "seeds"):
            if getattr(self, name) < 1:
                raise ConfigError(f"ModeConfig.{name}: must be >= 1, got {getattr(self, name)!r}")
        if self.train_seed < 0:
            raise ConfigError(f"ModeConfig.train_seed: must be >= 0, got {self.train_seed!r}")
        if not self.env_counts or min(self.env_counts) < 1:
            raise ConfigError(f"ModeConfig.env_counts: must be >= 1, got {self.env_counts!r}")
        self.spec(self.env_counts[0])   # FamilySpec validates the family fields
        self.model_config()             # and TokenModelConfig the token

    def spec(self, n_envs: int) -> FamilySpec:
        return FamilySpec(n_states=self.n_states, n_actions=self.n_actions, n_envs=int(n_envs),
                          diversity=self.diversity, n_unseen=self.n_unseen, seed=self.seed)

    def model_config(self) -> "TokenModelConfig":
        return TokenModelConfig(n_states=self.n_states, n_actions=self.n_actions,
                                d_model=self.d_model, n_layers=self.n_layers,
                                n_heads=self.n_heads, n_slots=self.n_slots, token=self.token)


PRESETS: dict[str, dict] = {
    "cpu": {},
    # the transition from ER to EL as |E| grows (same model and budget as cpu)
    "sweep": dict(env_counts=(1, 4, 16, 64, 256, 1024, 4096)),
    "tiny": dict(env_counts=(2, 16), n_unseen=2, n_seen_eval=2, d_model=16, n_layers=1,
                 n_heads=2, n_slots=4, steps=20, batch_size=8, seq_len=32,
                 eval_trajectories=4, bootstrap=50),
}


def preset_config(name: str, overrides=(), **kw) -> ModeConfig:
    """ModeConfig from a preset, then ``key=value`` strings (``--set``), then keyword values."""
    from l2world.config import build

    cfg = build(ModeConfig, PRESETS, [name], list(overrides))
    return dataclasses.replace(cfg, **kw) if kw else cfg


TOKENS = ("transition", "state-action")


@dataclass(frozen=True, kw_only=True)
class TokenModelConfig:
    n_states: int = 4      # |S|: input states and output classes
    n_actions: int = 2     # |A|
    d_model: int = 32      # D
    n_layers: int = 2
    n_heads: int = 4
    n_slots: int = 16
    token: str = "transition"   # see TokenModel

    def __post_init__(self):
        if self.token not in TOKENS:
            raise ConfigError(f"token: unknown {self.token!r}; valid: {', '.join(TOKENS)}")

    def sequence(self) -> SequenceConfig:
        return SequenceConfig(d_model=self.d_model, n_layers=self.n_layers,
                              n_heads=self.n_heads, n_slots=self.n_slots)


# ----------------------------------------------------------------------------- model


class TokenModel(nn.Module):
    """(states [B, T], actions [B, T]) int64 -> logits of s_{t+1} [B, T, S].

    Not one of the registered world models (``models.base``): those predict observations of
    a dataset's spec (raw vectors or frames, with their losses), this one classifies a discrete
    next state from integer tokens with its own embeddings, and building it through the
    registry would draw its initial weights in another order, so the documented numbers
    (docs/theory-mode.md) would not repeat. Its sequence stack is the project's
    ``SequenceModel``; its training loop the project's one (``train.loop``).

    The recurrent state is (sequence-model state, last s [B], last a [B]), or None at the start
    of a trajectory; ``forward`` on a segment continues from it exactly as ``step`` does.
    """

    def __init__(self, cfg: TokenModelConfig):
        super().__init__()
        self.config = cfg
        self.emb_s = nn.Embedding(cfg.n_states, cfg.d_model)
        self.emb_a = nn.Embedding(cfg.n_actions, cfg.d_model)
        embs = [self.emb_s, self.emb_a]
        if cfg.token == "transition":     # index n_states / n_actions: "no previous step"
            self.emb_ps = nn.Embedding(cfg.n_states + 1, cfg.d_model)
            self.emb_pa = nn.Embedding(cfg.n_actions + 1, cfg.d_model)
            embs += [self.emb_ps, self.emb_pa]
        self.seq = SequenceModel(cfg.sequence())
        self.head = nn.Linear(cfg.d_model, cfg.n_states)
        for emb in embs:
            nn.init.normal_(emb.weight, std=0.5)

    def _tokens(self, s, a, prev_s, prev_a):
        """s, a, prev_s, prev_a [B, T] -> tokens [B, T, D]."""
        x = self.emb_s(s) + self.emb_a(a)
        if self.config.token == "transition":
            x = x + self.emb_ps(prev_s) + self.emb_pa(prev_a)
        return x

    def _previous(self, states, actions, state):
        """(s_{t-1}, a_{t-1}) for each position [B, T], from the carried state or start."""
        B = states.shape[0]
        if state is None:
            first_s = states.new_full((B, 1), self.config.n_states)
            first_a = actions.new_full((B, 1), self.config.n_actions)
        else:
            first_s, first_a = state[1][:, None], state[2][:, None]
        return (torch.cat([first_s, states[:, :-1]], 1),
                torch.cat([first_a, actions[:, :-1]], 1))

    def forward(self, states, actions, state=None):
        """states, actions [B, T] -> (logits [B, T, S], recurrent state)."""
        x = self._tokens(states, actions, *self._previous(states, actions, state))
        y, seq_state = self.seq(x, None if state is None else state[0])
        return self.head(y), (seq_state, states[:, -1], actions[:, -1])

    def step(self, s, a, state=None):
        """s, a [B] -> (logits [B, S], recurrent state)."""
        prev_s, prev_a = self._previous(s[:, None], a[:, None], state)
        x = self._tokens(s, a, prev_s[:, 0], prev_a[:, 0])
        y, seq_state = self.seq.step(x, None if state is None else state[0])
        return self.head(y), (seq_state, s, a)


def sample_batch(P: np.ndarray, env: np.ndarray, T: int, rng: np.random.Generator):
    """One trajectory per entry of env [B] (indices into P [E, S, A, S']): s_0 and a_t uniform.
    -> (states [B, T + 1], actions [B, T]) int64."""
    B, (_, S, A, _) = len(env), P.shape
    cdf = P.cumsum(-1)
    states = np.empty((B, T + 1), dtype=np.int64)
    actions = rng.integers(0, A, size=(B, T))
    states[:, 0] = rng.integers(0, S, size=B)
    for t in range(T):
        c = cdf[env, states[:, t], actions[:, t]]
        states[:, t + 1] = np.minimum((rng.random(B)[:, None] > c).sum(-1), S - 1)
    return states, actions


def _training_streams(cfg: ModeConfig, n_envs: int) -> tuple[int, np.random.Generator]:
    """(torch seed, batch rng) of one model. train_seed 0 keeps the streams of the runs made
    before training seeds existed (their documented numbers repeat); others get their own."""
    if cfg.train_seed == 0:
        return cfg.seed, np.random.default_rng([cfg.seed, n_envs, 7])
    ss = np.random.SeedSequence([cfg.seed, n_envs, 7, cfg.train_seed])
    return int(ss.generate_state(1)[0]), np.random.default_rng(ss)


@dataclass(frozen=True)
class SignalAt:
    """A deterministic interrupt for tests, as ``train_model``'s ``on_step``: after step
    ``step`` of the model with ``n_envs`` envs, SIGTERM this process (``parent=False``: its
    handler runs before the next step), or SIGTERM the parent and wait to be terminated
    (``parent=True``: a training worker, which then never finishes)."""

    n_envs: int
    step: int
    parent: bool = False

    def __call__(self, n_envs: int, step: int) -> None:
        if (n_envs, step) != (self.n_envs, self.step):
            return
        if self.parent:  # the parent's terminate() must end this worker, not stop its loop
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getppid() if self.parent else os.getpid(), signal.SIGTERM)
        while self.parent:
            time.sleep(1)


def train_model(cfg: ModeConfig, n_envs: int, log=None, on_step=None,
                run: Path | None = None) -> tuple[TokenModel, list[float]]:
    """Cross-entropy training on fresh trajectories of the family's first n_envs envs, in
    the one training loop (``train.loop``): ``run`` gets its ``ckpt.pt`` (every
    ``CKPT_EVERY`` steps and on SIGINT/SIGTERM, which then raise ``Stopped``) and
    ``metrics.jsonl``, and a rerun resumes from the checkpoint to the same weights; without
    ``run`` a temporary directory holds them. ``on_step(n_envs, step)`` is called after every
    optimiser step (1-based)."""
    if run is None:
        with tempfile.TemporaryDirectory(prefix="l2world-mode-") as tmp:
            return train_model(cfg, n_envs, log, on_step, Path(tmp))
    from l2world.train.loop import check_finite, restore_rng, rng_states, run_loop, save_atomic
    torch.set_num_threads(cfg.threads)
    torch_seed, rng = _training_streams(cfg, n_envs)
    torch.manual_seed(torch_seed)
    P = make_family(cfg.spec(n_envs)).train
    model = TokenModel(cfg.model_config())
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.steps,
                                                pct_start=0.1)
    run, cpu = Path(run), torch.device("cpu")
    run.mkdir(parents=True, exist_ok=True)
    mode, step, losses = json.loads(json.dumps(dataclasses.asdict(cfg))), 0, []
    ckpt = torch.load(run / "ckpt.pt", weights_only=False) if (run / "ckpt.pt").exists() else None
    if ckpt is not None:
        if changed := _changed_keys(ckpt["mode"], mode):
            raise L2WorldError(f"{run}: a checkpoint of another config (differs in "
                               f"{', '.join(changed)}); choose another --out")
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        rng.bit_generator.state = ckpt["rng"]
        restore_rng(ckpt, cpu)
        step, losses = ckpt["step"], list(ckpt["losses"])

    def save(path: Path):
        save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(),
                     "scheduler": sched.state_dict(), "step": step, "losses": losses,
                     "rng": rng.bit_generator.state, **rng_states(cpu), "mode": mode}, path)

    def step_fn(i: int) -> dict:
        nonlocal step
        st, ac = sample_batch(P, rng.integers(0, n_envs, cfg.batch_size), cfg.seq_len, rng)
        st, ac = torch.from_numpy(st), torch.from_numpy(ac)
        logits, _ = model(st[:, :-1], ac)
        loss = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), st[:, 1:].reshape(-1))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        check_finite(run, i, loss.item(), grad_norm)
        opt.step()
        sched.step()
        losses.append(loss.item())
        step = i + 1
        if log and step % max(1, cfg.steps // 5) == 0:
            log(f"  {run_name(n_envs, cfg.train_seed)} step {step}/{cfg.steps} "
                f"loss {np.mean(losses[-20:]):.4f}")
        return {"loss": losses[-1]}

    run_loop(step_fn, save, run, step, cfg.steps, resumed=ckpt is not None,
             ckpt_every=CKPT_EVERY,
             on_step=None if on_step is None else (lambda k: on_step(n_envs, k)))
    return model, losses


# ----------------------------------------------------------------------------- run dirs


def save_run(run: Path, name: str, cfg: ModeConfig, n_envs: int, model: TokenModel,
             losses: list[float]) -> Path:
    run = Path(run)
    run.mkdir(parents=True, exist_ok=True)
    meta = {"name": name, "family": cfg.spec(n_envs).to_dict(),
            "model": dataclasses.asdict(model.config), "mode": dataclasses.asdict(cfg),
            "losses": losses}
    from l2world.train.loop import save_atomic
    save_atomic(model.state_dict(), run / "model.pt")
    atomic_write(run / "config.json", lambda p: p.write_text(json.dumps(meta, indent=1)))
    return run


def load_run(run: Path) -> tuple[dict, FamilySpec, TokenModel]:
    run = Path(run)
    if not (run / "config.json").is_file() or not (run / "model.pt").is_file():
        raise L2WorldError(f"{run}: not a mode run directory (needs config.json and model.pt)")
    meta = json.loads((run / "config.json").read_text())
    # runs written before the transition token existed used state-action tokens
    model = TokenModel(TokenModelConfig(**{"token": "state-action", **meta["model"]}))
    model.load_state_dict(torch.load(run / "model.pt", weights_only=True))
    return meta, FamilySpec.from_dict(meta["family"]), model.eval()


# keys that do not change a trained model's weights (evaluation, speed, the other models)
_EVAL_ONLY = ("env_counts", "n_unseen", "n_seen_eval", "eval_trajectories", "bootstrap",
              "threads", "workers", "seeds")


def run_name(n_envs: int, train_seed: int = 0) -> str:
    """gsa-E<|E|> for training seed 0 (the name runs had before seeds), gsa-E<|E|>-s<k>."""
    return f"gsa-E{n_envs}" + (f"-s{train_seed}" if train_seed else "")


def _trained_with(run: Path, cfg: ModeConfig) -> bool:
    """True if run holds a finished model of cfg; False if there is none; an error if the run
    there was trained with another config (never overwritten)."""
    if not ((run / "config.json").is_file() and (run / "model.pt").is_file()):
        return False
    diff = _changed_keys(json.loads((run / "config.json").read_text())["mode"],
                         json.loads(json.dumps(dataclasses.asdict(cfg))))
    if diff:
        raise L2WorldError(f"{run}: trained with another config (differs in "
                           f"{', '.join(diff)}); choose another --out")
    return True


def _changed_keys(old: dict, new: dict) -> list[str]:
    """Keys of two ModeConfig dicts that change a model's weights and differ."""
    old = {"train_seed": 0, **old}  # runs from before training seeds: train_seed 0
    return sorted(k for k in set(old) | set(new)
                  if k not in _EVAL_ONLY and old.get(k) != new.get(k))


def _train_and_save(cfg: ModeConfig, n_envs: int, run: Path, on_step=None) -> Path:
    """Train (or resume) into ``run``; a finished run dir holds config.json, model.pt and
    metrics.jsonl (the training checkpoint is removed once model.pt is written)."""
    model, losses = train_model(cfg, n_envs, log=lambda m: print(m, flush=True),
                                on_step=on_step, run=run)
    save_run(run, run_name(n_envs, cfg.train_seed), cfg, n_envs, model, losses)
    (Path(run) / "ckpt.pt").unlink()
    return Path(run)


def _train_stage(cfg: ModeConfig, n_envs: int, run: Path, on_step=None) -> Path:
    """A training stage. In a worker process of the stage runner a stop (its parent's SIGTERM
    on an interrupt) ends the process with 130 once the checkpoint is written, so the parent
    does not wait for it; in this process the stop propagates (the CLI exits 130)."""
    import multiprocessing as mp

    from l2world.train.loop import Stopped
    try:
        return _train_and_save(cfg, n_envs, run, on_step)
    except Stopped:
        if mp.parent_process() is None:
            raise
        os._exit(130)


def _terminate(signum, frame):
    raise KeyboardInterrupt("terminated")


# ----------------------------------------------------------------------------- evaluation


def log_bins(T: int) -> np.ndarray:
    """Edges over context length t in [0, T): 0, 1, 2, 4, ..., T (``eval.stats.log_bins``,
    one octave per bin, with the t = 0 bin)."""
    from l2world.eval.stats import log_bins as bins
    return bins(T - 1, per_octave=1, start=0)


def prefix_counts(states, actions, S: int, A: int) -> np.ndarray:
    """Counts of the transitions before position t: [n, T + 1] states, [n, T] actions ->
    [n, T, S, A, S'] (position t holds transitions 0 .. t-1)."""
    n, T = actions.shape
    flat = (states[:, :-1] * A + actions) * S + states[:, 1:]
    onehot = np.zeros((n, T, S * A * S), dtype=np.int64)
    np.put_along_axis(onehot, flat[..., None], 1, axis=-1)
    c = np.cumsum(onehot, axis=1) - onehot
    return c.reshape(n, T, S, A, S)


@torch.no_grad()
def tv_on_trajectories(model: TokenModel, spec: FamilySpec, train: np.ndarray, P0: np.ndarray,
                       states, actions) -> dict[str, np.ndarray]:
    """TV at every position [n, T] of the model and the ideal learners vs the true P0."""
    S, A = P0.shape[0], P0.shape[1]
    n, T = actions.shape
    s, a = states[:, :-1], actions
    truth = P0[s, a]                                                     # [n, T, S']
    logits, _ = model(torch.from_numpy(s), torch.from_numpy(a))
    out = {"model": 0.5 * np.abs(torch.softmax(logits.double(), -1).numpy() - truth).sum(-1)}
    counts = prefix_counts(states, actions, S, A).reshape(n * T, S, A, S)
    r, sq, aq = np.arange(n * T), s.reshape(-1), a.reshape(-1)
    for name, fn in (("ER-argmax", lambda c: er_argmax(c, train)),
                     ("ER-bayes", lambda c: er_bayes(c, train)), ("EL-counts", el_counts),
                     ("EL-bayes", lambda c: el_family(c, base_tensor(spec), spec.diversity,
                                                      spec.env_concentration))):
        pred = fn(counts)[r, sq, aq].reshape(n, T, S)
        out[name] = 0.5 * np.abs(pred - truth).sum(-1)
    out["prior"] = 0.5 * np.abs(train.mean(0)[s, a] - truth).sum(-1)
    return out


def evaluate_run(model: TokenModel, spec: FamilySpec, cfg: ModeConfig, results: Path,
                 name: str) -> dict:
    """Per-env binned curves {learner: {"seen"/"unseen": [n_env, n_bins]}} and a results file."""
    from l2world.eval.results import write_rows

    fam = make_family(spec)
    n_seen = min(cfg.n_seen_eval, spec.n_envs)
    envs = ([("seen", fam.train[i], fam.train_ids[i]) for i in range(n_seen)]
            + [("unseen", fam.unseen[i], fam.unseen_ids[i]) for i in range(spec.n_unseen)])
    edges = log_bins(cfg.seq_len)
    curves = {k: {"seen": [], "unseen": []} for k in ("model", *REFERENCES)}
    first = True
    for j, (split, P0, eid) in enumerate(envs):
        rng = np.random.default_rng([cfg.seed, spec.n_envs, 11, j])
        st, ac = sample_batch(P0[None], np.zeros(cfg.eval_trajectories, dtype=np.int64),
                              cfg.seq_len, rng)
        tv = tv_on_trajectories(model, spec, fam.train, P0, st, ac)
        n, T = ac.shape
        traj, t = np.repeat(np.arange(n), T), np.tile(np.arange(T), n)
        for k, v in tv.items():
            write_rows(results, name if k == "model" else k, spec.label, f"mode-{split}",
                       np.full(n * T, eid), np.full(n * T, split == "seen"), traj, t, "tv",
                       v.reshape(-1), mode="wt" if first else "at")
            first = False
            binned = [v[:, lo:hi].mean() for lo, hi in zip(edges[:-1], edges[1:])]
            curves[k][split].append(binned)
    return {k: {sp: np.array(c) for sp, c in d.items()} for k, d in curves.items()}


# ----------------------------------------------------------------------------- diagnosis


def fit_lambda(model_tv, er_tv, el_tv) -> float:
    """argmin_lambda sum_b (model - lambda EL - (1 - lambda) ER)^2, clipped to [0, 1]."""
    m, er, el = map(np.asarray, (model_tv, er_tv, el_tv))
    d = el - er
    den = float((d * d).sum())
    return 0.5 if den == 0 else float(np.clip((d * (m - er)).sum() / den, 0.0, 1.0))


def diagnose(curves: dict, n_boot: int, seed: int = 0) -> dict:
    """lambda (with a bootstrap 95% CI over envs) and RMS distances, per seen/unseen."""
    out = {}
    rng = np.random.default_rng([seed, 5])
    for split in ("seen", "unseen"):
        m, er, el = (curves[k][split] for k in ("model", "ER-bayes", "EL-bayes"))
        if len(m) == 0:
            continue
        lam = fit_lambda(m.mean(0), er.mean(0), el.mean(0))
        boots = [fit_lambda(m[i].mean(0), er[i].mean(0), el[i].mean(0))
                 for i in rng.integers(0, len(m), size=(n_boot, len(m)))]
        dist = {k: float(np.sqrt(((m.mean(0) - curves[k][split].mean(0)) ** 2).mean()))
                for k in REFERENCES if k in curves}
        out[split] = {"lambda": lam, "lambda_ci": [float(np.percentile(boots, 2.5)),
                                                   float(np.percentile(boots, 97.5))],
                      "distance": dist, "verdict": verdict(dist), "n_envs_eval": int(len(m))}
    return out


def verdict(distance: dict) -> str:
    """"no ICL" where the model is closer to the context-free prior than to both ideal ends
    (it ignores its context: lambda alone would call such a model EL on seen envs), else the
    nearer end, "ER" (ER-bayes) or "EL" (EL-bayes). distance: RMS distances by reference."""
    if distance["prior"] < min(distance["ER-bayes"], distance["EL-bayes"]):
        return "no ICL"
    return "EL" if distance["EL-bayes"] < distance["ER-bayes"] else "ER"


def summarise(curves: dict) -> dict:
    """Mean and 95% CI half-width (t-interval, ``eval.stats``) over envs of each binned
    curve."""
    from l2world.eval.stats import mean_ci_along
    out = {}
    for k, d in curves.items():
        for sp, c in d.items():
            if len(c):
                mean, half = mean_ci_along(c, 0)
                out.setdefault(k, {})[sp] = {"mean": mean.tolist(), "ci": half.tolist()}
    return out


def _evaluate_stage(run: Path, bootstrap: int, out: Path) -> Path:
    """Evaluate one run dir: ``results/<name>.csv.gz``, then its binned curves (exact, for
    the summary) in ``curves/<name>.json``, the stage's last file."""
    from l2world.data.format import write_json_atomic

    meta, spec, model = load_run(run)
    name = meta["name"]
    rcfg = ModeConfig(**{**meta["mode"], "bootstrap": bootstrap})
    (out / "results").mkdir(parents=True, exist_ok=True)
    curves = evaluate_run(model, spec, rcfg, out / "results" / f"{name}.csv.gz", name)
    path = out / "curves" / f"{name}.json"
    path.parent.mkdir(exist_ok=True)
    write_json_atomic(path, {"run": str(Path(run).resolve()), "curves": {
        k: {sp: c.tolist() for sp, c in d.items()} for k, d in curves.items()}})
    return path


def _evaluated(run: Path, results: Path, path: Path) -> bool:
    """The results file is there and ``path`` holds the curves of ``run`` (not of another run
    of that name), written after its model."""
    from l2world.experiments.outputs import older

    try:
        ok = json.loads(path.read_text())["run"] == str(Path(run).resolve())
    except (OSError, ValueError, KeyError):  # not there, or of another layout: evaluate again
        return False
    return ok and results.is_file() and not older(path, [Path(run) / "model.pt"])


def _summary_stage(out: Path, runs: list[tuple[str, Path]], bootstrap: int, command: str,
                   t0: float, stamp: dict) -> dict:
    """Diagnose every run from its curves: ``mode.png``, ``mode_vs_envs.png``, ``report.md``
    (``theory.mode_report``), then ``mode.json`` and its stamp (the stage's inputs)."""
    from l2world.experiments.outputs import write_stamp
    from l2world.theory import mode_report

    summary, all_curves = {"models": {}, "command": command}, {}
    for name, run in runs:
        meta = json.loads((Path(run) / "config.json").read_text())
        spec, rcfg = FamilySpec.from_dict(meta["family"]), ModeConfig(
            **{**meta["mode"], "bootstrap": bootstrap})
        saved = json.loads((out / "curves" / f"{name}.json").read_text())["curves"]
        curves = {k: {sp: np.array(c) for sp, c in d.items()} for k, d in saved.items()}
        all_curves[name] = curves
        summary["models"][name] = {
            "n_envs": spec.n_envs, "train_seed": rcfg.train_seed,
            "family": spec.to_dict(), "final_loss": float(np.mean(meta["losses"][-20:])),
            "bins": log_bins(rcfg.seq_len).tolist(),
            "diagnosis": diagnose(curves, bootstrap, rcfg.seed),
            "curves": summarise(curves)}
    summary["by_envs"] = mode_report.over_seeds(summary)
    summary["seconds"] = time.time() - t0
    mode_report.write(summary, all_curves, out)
    atomic_write(out / "mode.json", lambda p: p.write_text(json.dumps(summary, indent=1)))
    write_stamp(out / "mode.json", stamp)
    return summary


def mode_stages(out: Path, cfg: ModeConfig, runs=(), command: str = "l2world theory mode",
                on_step=None, t0: float | None = None) -> list:
    """The stages of ``run_mode`` (``experiments.runner``): ``train <name>`` per model of cfg
    (none when ``runs`` are given), ``evaluate <name>`` per run, ``summary``."""
    from functools import partial

    from l2world.experiments import outputs
    from l2world.experiments.runner import Output, Stage

    out = Path(out)
    stages = []
    if not runs:
        plan = {run_name(E, k): (dataclasses.replace(cfg, train_seed=k), E)
                for E in cfg.env_counts for k in range(cfg.seeds)}
        runs = [out / "runs" / name for name in plan]
        stages = [Stage(f"train {name}", _train_stage, (*plan[name], out / "runs" / name,
                                                          on_step),
                        outputs=(Output(out / "runs" / name, partial(
                            _trained_with, out / "runs" / name, plan[name][0])),))
                  for name in plan]
        names = list(plan)
    else:
        names = [load_run(r)[0]["name"] for r in runs]     # fail early on a bad run dir
    trained = {s.name for s in stages}
    for name, run in zip(names, runs):
        path = out / "curves" / f"{name}.json"
        stages.append(Stage(f"evaluate {name}", _evaluate_stage, (Path(run), cfg.bootstrap, out),
                            inputs=tuple({f"train {name}"} & trained), here=True,
                            outputs=(Output(path, partial(
                                _evaluated, run, out / "results" / f"{name}.csv.gz", path)),)))
    stamp = {"runs": [str(Path(r).resolve()) for r in runs], "bootstrap": cfg.bootstrap,
             "command": command}
    done = outputs.newer(outputs.stamped(out / "mode.json", stamp), out / "mode.json",
                         [out / "curves" / f"{n}.json" for n in names])
    stages.append(Stage("summary", _summary_stage,
                        (out, list(zip(names, map(Path, runs))), cfg.bootstrap, command,
                         time.time() if t0 is None else t0, stamp),
                        inputs=tuple(f"evaluate {n}" for n in names), outputs=(done,),
                        here=True))
    return stages


def run_mode(out: Path, cfg: ModeConfig | None = None, runs=(), log=print,
             command: str = "l2world theory mode", on_step=None) -> dict:
    """Train cfg's models into out/runs (unless ``runs`` given), evaluate, diagnose, write
    out/results/*.csv.gz, out/curves/*.json, out/mode.json, out/mode.png,
    out/mode_vs_envs.png and out/report.md (``theory.mode_report``), as stages
    (``mode_stages``): a rerun skips every stage whose output is complete (a finished model
    trained with the same weights-relevant config, an evaluation of the run as it is now, a
    summary of these evaluations) and resumes a killed training from its checkpoint. Models
    train ``cfg.workers`` at a time in their own processes. on_step: see ``train_model``."""
    from l2world.experiments.runner import run_stages

    out = Path(out)
    cfg = cfg or ModeConfig()
    stages = mode_stages(out, cfg, runs, command, on_step, time.time())
    todo = [s for s in stages if s.name.startswith("train ") and not s.complete()]
    jobs = cfg.workers if len(todo) > 1 else 1
    if todo:
        log(f"training {', '.join(s.name[len('train '):] for s in todo)} "
            f"({min(jobs, len(todo))} at a time)")
    # SIGTERM stops the job like Ctrl-C (the CLI exits 130); a model being trained
    # checkpoints first (its loop's own handler) and resumes on the next run
    main = threading.current_thread() is threading.main_thread()   # signal needs main
    old = signal.signal(signal.SIGTERM, _terminate) if main else None
    try:
        values = run_stages(stages, jobs, log, progress=False, threads=None, stop_workers=True)
    finally:
        if main:
            signal.signal(signal.SIGTERM, old)
    return values.get("summary") or json.loads((out / "mode.json").read_text())
