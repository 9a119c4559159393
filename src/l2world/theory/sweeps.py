"""Monte-Carlo runs of the ideal learners against Theorem 1, and the sweeps behind insights
(1)-(3) of paper Sec. 3.3: |E| (envs), |S||A| (complexity), w (diversity) and the in-weights
error eps of the ER models (iwl). Each distinct family is run once and written to
``OUT/results/<family>.csv.gz`` (aggregates, bounds) and ``<family>__repeats.csv.gz`` (one row
per Monte-Carlo context); ``OUT/summary.json`` holds constants, crossings and bound checks.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from l2world.config import ConfigError
from l2world.theory import bounds as B
from l2world.theory.learners import el_counts, imperfect_models, posterior
from l2world.theory.mdp import FamilySpec, make_family, sample_counts, tv_per_query

MODELS = ("ER-argmax", "ER-bayes", "EL-counts")
SWEEPS = ("envs", "complexity", "diversity", "iwl")
# Grid on which the two bound curves are compared (they are closed forms, so far beyond t_max).
T_DENSE = np.unique(np.round(10 ** np.arange(0, 12.0001, 0.025)))


@dataclass(frozen=True, kw_only=True)
class BoundsConfig:
    """``l2world theory bounds``: the base family, the Monte Carlo and the sweeps."""

    n_states: int = 4                 # base family |S|
    n_actions: int = 2                # base family |A|
    n_envs: int = 16                  # base family |E|
    diversity: float = 0.5            # base family w
    base_concentration: float = 1.0
    env_concentration: float = 1.0
    n_unseen: int = 4                 # unseen e0 per family
    n_seen_eval: int = 4              # seen e0 per family (the first training envs)
    repeats: int = 100                # Monte-Carlo contexts per e0 (nested over T)
    t_max: int = 10_000_000           # largest T (counts are sampled, so T costs nothing)
    t_per_decade: int = 4             # log-spaced T grid 1 .. t_max
    delta: float = 0.05               # EL bound confidence 1 - delta
    el_beta: float = 0.0              # EL add-beta smoothing (0: plain counts, uniform if unseen)
    seed: int = 0
    sweep_envs: tuple = (1, 4, 16, 64, 256, 1024, 4096, 10_000)          # |E|
    sweep_complexity: tuple = ((2, 2), (4, 2), (4, 4), (8, 4), (16, 4))  # (|S|, |A|)
    sweep_diversity: tuple = (0.0, 0.05, 0.2, 0.5, 1.0)                   # w
    sweep_iwl: tuple = (0.0, 0.02, 0.1, 0.3)                              # eps of p_hat_e

    def __post_init__(self):
        for name in ("sweep_envs", "sweep_complexity", "sweep_diversity", "sweep_iwl"):
            v = getattr(self, name)
            if not isinstance(v, (list, tuple)) or not v:
                raise ConfigError(f"BoundsConfig.{name}: must be a non-empty list, got {v!r}")
            object.__setattr__(self, name, tuple(tuple(x) if isinstance(x, list) else x
                                                 for x in v))
        for name, lo in (("repeats", 2), ("t_max", 1), ("t_per_decade", 1), ("n_seen_eval", 1)):
            if getattr(self, name) < lo:
                raise ConfigError(f"BoundsConfig.{name}: must be >= {lo}, got "
                                  f"{getattr(self, name)!r}")
        if not 0 < self.delta < 1:
            raise ConfigError(f"BoundsConfig.delta: must be in (0, 1), got {self.delta!r}")
        if self.el_beta < 0:
            raise ConfigError(f"BoundsConfig.el_beta: must be >= 0, got {self.el_beta!r}")
        if any(len(x) != 2 for x in self.sweep_complexity if isinstance(x, tuple)) or not all(
                isinstance(x, tuple) for x in self.sweep_complexity):
            raise ConfigError("BoundsConfig.sweep_complexity: must be [S, A] pairs, got "
                              f"{self.sweep_complexity!r}")
        if not all(0 <= e <= 1 for e in self.sweep_iwl):
            raise ConfigError(f"BoundsConfig.sweep_iwl: must be in [0, 1], got {self.sweep_iwl}")
        for name in SWEEPS:
            sweep_families(self, name)      # FamilySpec validates every swept value

    def spec(self, **changes) -> FamilySpec:
        base = {f.name: getattr(self, f.name) for f in dataclasses.fields(FamilySpec)}
        return FamilySpec(**{**base, **changes})


PRESETS = {
    "cpu": {},
    "tiny": {"n_envs": 4, "n_unseen": 2, "n_seen_eval": 2, "repeats": 16, "t_max": 1000,
             "t_per_decade": 3, "sweep_envs": (1, 4, 32), "sweep_complexity": ((2, 2), (4, 2)),
             "sweep_diversity": (0.1, 0.5), "sweep_iwl": (0.0, 0.1)},
    "paper": {"n_unseen": 8, "n_seen_eval": 8, "repeats": 400, "t_max": 100_000_000},
}


def t_grid(cfg: BoundsConfig) -> np.ndarray:
    """Log-spaced context lengths 1 .. t_max, t_per_decade per decade, t_max included."""
    t = np.round(10 ** np.arange(0, np.log10(cfg.t_max) + 1e-9, 1 / cfg.t_per_decade))
    return np.unique(np.append(t, cfg.t_max)).astype(np.int64)


def sweep_families(cfg: BoundsConfig, name: str) -> list[tuple[float, FamilySpec, float]]:
    """[(swept value, family spec, eps)] of one sweep; the other dials stay at the base."""
    if name == "envs":
        return [(e, cfg.spec(n_envs=e), 0.0) for e in cfg.sweep_envs]
    if name == "complexity":
        return [(s * a, cfg.spec(n_states=s, n_actions=a), 0.0) for s, a in cfg.sweep_complexity]
    if name == "diversity":
        return [(w, cfg.spec(diversity=w), 0.0) for w in cfg.sweep_diversity]
    if name == "iwl":
        return [(eps, cfg.spec(), eps) for eps in cfg.sweep_iwl]
    raise ConfigError(f"unknown sweep {name!r}; valid: {', '.join(SWEEPS)}, all")


def family_label(spec: FamilySpec, eps: float) -> str:
    return spec.label + (f";iwl={eps:g}" if eps else "")


def file_stem(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "_", label.replace("=", ""))


@dataclass
class FamilyRun:
    """Measured errors of one family. Per split ("seen", "unseen"): ids [U], tv and tv_max
    {model: [U, R, nT]} (mean and max over queries), bound_er [U, nT], match (best_match)."""

    label: str
    spec: FamilySpec
    eps: float
    constants: B.Constants
    t: np.ndarray
    splits: dict
    bound_el: np.ndarray
    seconds: float = 0.0


def _errors(P0: np.ndarray, models: np.ndarray, t, cfg: BoundsConfig, rng):
    """TV of each learner to P0 [S, A, S'] per context: (mean, max over queries) [3, R, nT]."""
    tv = np.empty((len(MODELS), cfg.repeats, len(t)))
    tv_max = np.empty_like(tv)
    flat = models.reshape(len(models), -1)
    for i, c in enumerate(sample_counts(P0, cfg.repeats, t, rng)):
        # one likelihood pass for both ER learners: the posterior's argmax is e_hat
        w = posterior(c, models)
        preds = (models[w.argmax(-1)], (w @ flat).reshape(c.shape), el_counts(c, cfg.el_beta))
        for m, p in enumerate(preds):
            d = tv_per_query(p, P0)                                   # [R, S, A]
            tv[m, :, i], tv_max[m, :, i] = d.mean((1, 2)), d.max((1, 2))
    return tv, tv_max


def run_family(spec: FamilySpec, eps: float, cfg: BoundsConfig) -> FamilyRun:
    """All learners on seen and unseen e0 of one family over the T grid."""
    start = time.perf_counter()
    fam = make_family(spec)
    models = imperfect_models(fam.train, eps, spec.seed)
    const = B.family_constants(models, cfg.delta)
    t = t_grid(cfg)
    label = family_label(spec, eps)
    # Contexts depend on the seed and e0's tensor only (common random numbers): every family
    # that shares e0 (|E| and eps sweeps) sees the same contexts, so EL's curves coincide
    # and ER's differences are not Monte-Carlo noise.
    key = int(hashlib.sha1(spec.tensor_key().encode()).hexdigest()[:15], 16)
    n_seen = min(cfg.n_seen_eval, spec.n_envs)
    targets = {"seen": (fam.train[:n_seen], fam.train_ids[:n_seen]),
               "unseen": (fam.unseen, fam.unseen_ids)}
    splits = {}
    for code, (split, (P, ids)) in enumerate(targets.items()):
        errs = [_errors(p, models, t, cfg, np.random.default_rng([cfg.seed, key, code, j]))
                for j, p in enumerate(P)]
        match = B.best_match(models, P) if len(P) else {}
        splits[split] = {
            "ids": list(ids), "match": match,
            "tv": {m: np.array([e[0][k] for e in errs]).reshape(len(P), cfg.repeats, len(t))
                   for k, m in enumerate(MODELS)},
            "tv_max": {m: np.array([e[1][k] for e in errs]).reshape(len(P), cfg.repeats, len(t))
                       for k, m in enumerate(MODELS)},
            "bound_er": B.er_bound(t, const.n_envs, const.alpha, const.max_tv,
                                   match["bme"][:, None] if len(P) else 0.0)}
    bound_el = B.el_bound(t, spec.n_states, spec.n_actions, cfg.delta)
    return FamilyRun(label, spec, eps, const, t, splits, bound_el, time.perf_counter() - start)


def _mean_ci(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and 95 % t-interval half-width over axis 1 of [U, R, nT] -> [U, nT] each."""
    from l2world.eval.stats import mean_ci_along  # here: scipy; keeps `l2world --help` fast
    return mean_ci_along(x, 1)


def _bound_of(run: FamilyRun, split: str, model: str) -> np.ndarray:
    if model.startswith("ER"):
        return run.splits[split]["bound_er"]
    return np.broadcast_to(run.bound_el, run.splits[split]["bound_er"].shape)


def check_family(run: FamilyRun, delta: float) -> dict:
    """Every measured point against its bound: {check: {"n_points", "violations"}}; each
    violation names the split, e0, T and the excess (``bounds.violations``)."""
    q = 1 - delta
    valid = run.t > run.constants.el_t_min
    checks = {}

    def add(name, split, ids, measured, bound, ci=None, mask=None):
        c = checks.setdefault(name, {"n_points": 0, "violations": []})
        for j, env in enumerate(ids):
            m = np.ones(len(run.t), bool) if mask is None else mask
            c["n_points"] += int(m.sum())
            for v in B.violations(run.t, measured[j], bound[j], None if ci is None else ci[j], m):
                c["violations"].append({"split": split, "env_id": env, **v})

    for split, s in run.splits.items():
        for model in MODELS:
            bound = _bound_of(run, split, model)
            mean, ci = _mean_ci(s["tv"][model])
            if model.startswith("ER"):
                add(f"{model} mean <= bound-ER", split, s["ids"], mean, bound, ci)
                continue
            add("EL-counts mean <= bound-EL", split, s["ids"], mean, bound, ci, valid)
            add(f"EL-counts q{q:.0%} <= bound-EL", split, s["ids"],
                np.quantile(s["tv"][model], q, axis=1), bound, None, valid)
            add(f"EL-counts max-query q{q:.0%} <= bound-EL", split, s["ids"],
                np.quantile(s["tv_max"][model], q, axis=1), bound, None, valid)
            add(f"EL-counts q{q:.0%} <= bound-EL at T <= T_min (outside the theorem)", split,
                s["ids"], np.quantile(s["tv"][model], q, axis=1), bound, None, ~valid)
    return checks


def summarise(run: FamilyRun, delta: float) -> dict:
    """Constants, per-e0 matches, crossings and bound checks of one family (JSON-ready)."""
    out = {"label": run.label, "spec": run.spec.to_dict(), "iwl_eps": run.eps,
           "constants": run.constants.to_dict(), "seconds": round(run.seconds, 3),
           "t": run.t.tolist(), "splits": {}}
    dense_el = B.el_bound(T_DENSE, run.spec.n_states, run.spec.n_actions, delta)
    c = run.constants
    for split, s in run.splits.items():
        if not s["ids"]:
            continue
        mean = {m: s["tv"][m].mean((0, 1)) for m in MODELS}
        bme = s["match"]["bme"]
        dense_er = B.er_bound(T_DENSE, run.constants.n_envs, run.constants.alpha,
                              run.constants.max_tv, bme.mean())
        bound_x = B.crossing(T_DENSE, dense_er, dense_el)
        bound_x["el_bound_valid"] = bool(bound_x["t"] is not None
                                         and bound_x["t"] > run.constants.el_t_min)
        out["splits"][split] = {
            "envs": [{"env_id": e, "bme": float(b), "bme_env": int(i), "kl_env": int(k),
                      "rkl_env": int(rk), "tv_kl_env": float(tk),
                      "kl_env_is_bme_env": bool(i == k),
                      "er_bound_fails_beyond_t": B.er_fail_t(c.n_envs, c.alpha, b, tk)}
                     for e, b, i, k, rk, tk in zip(
                         s["ids"], bme, s["match"]["bme_env"], s["match"]["kl_env"],
                         s["match"]["rkl_env"], s["match"]["tv_kl_env"])],
            # how often the proof's three "closest" envs differ (docs/theory.md)
            "closest_differ": {
                "n": len(bme),
                "forward_kl_vs_tv": int((s["match"]["kl_env"] != s["match"]["bme_env"]).sum()),
                "reverse_kl_vs_tv": int((s["match"]["rkl_env"] != s["match"]["bme_env"]).sum())},
            "mean_bme": float(bme.mean()),
            "tv_at_t_max": {m: float(v[-1]) for m, v in mean.items()},
            "crossing": {"measured_argmax": B.crossing(run.t, mean["ER-argmax"],
                                                       mean["EL-counts"]),
                         "measured_bayes": B.crossing(run.t, mean["ER-bayes"],
                                                      mean["EL-counts"]),
                         "bound": bound_x},
            "el_below_argmax_at": run.t[mean["EL-counts"] < mean["ER-argmax"]].tolist()}
    out["checks"] = check_family(run, delta)
    return out


def write_family(run: FamilyRun, results_dir: Path, delta: float) -> list[Path]:
    """The family's two results files (``l2world.eval.results`` format)."""
    from l2world.eval.results import write_rows
    results_dir.mkdir(parents=True, exist_ok=True)
    agg = results_dir / f"{file_stem(run.label)}.csv.gz"
    rep = results_dir / f"{file_stem(run.label)}__repeats.csv.gz"
    fresh = {agg, rep}                      # written ("wt", with the header) on first use
    nT, q = len(run.t), 1 - delta
    for split, s in run.splits.items():
        U, ids, seen = len(s["ids"]), np.array(s["ids"], dtype=object), int(split == "seen")
        if not U:
            continue
        env_t, t_t = np.repeat(ids, nT), np.tile(run.t, U)

        def rows(path, model, metric, values, env=env_t, t=t_t, traj=None):
            values = np.asarray(values).ravel()
            traj = np.full(len(values), -1) if traj is None else traj
            write_rows(path, model, run.label, split, env, np.full(len(values), seen), traj,
                       t, metric, values, mode="wt" if path in fresh else "at")
            fresh.discard(path)

        R = s["tv"][MODELS[0]].shape[1]
        for model in MODELS:
            x, bound = s["tv"][model], _bound_of(run, split, model)
            mean, ci = _mean_ci(x)
            rows(rep, model, "tv", x, np.repeat(ids, R * nT), np.tile(run.t, U * R),
                 np.tile(np.repeat(np.arange(R), nT), U))
            rows(agg, model, "tv", mean)
            rows(agg, model, "tv_ci95", ci)
            rows(agg, model, f"tv_q{round(100 * q)}", np.quantile(x, q, axis=1))
            rows(agg, model, f"tv_max_q{round(100 * q)}", np.quantile(s["tv_max"][model], q, 1))
            rows(agg, model, "p_exceed", (x > bound[:, None, :]).mean(1))
        rows(agg, "bound-ER", "bound", s["bound_er"])
        rows(agg, "bound-EL", "bound", np.tile(run.bound_el, U))
        rows(agg, "bound-EL", "valid", np.tile(run.t > run.constants.el_t_min, U).astype(int))
        for metric in ("bme", "tv_kl_env"):
            rows(agg, "bound-ER", metric, s["match"][metric], ids, np.full(U, -1))
    return [agg, rep]


def run_bounds(cfg: BoundsConfig, out: Path, sweeps=SWEEPS, progress: bool = True) -> dict:
    """Run the sweeps, write OUT/results/*.csv.gz, OUT/config.json and OUT/summary.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    plan = {name: sweep_families(cfg, name) for name in sweeps}
    summary = {"config": dataclasses.asdict(cfg), "sweeps": {}, "families": {}}
    (out / "config.json").write_text(json.dumps(summary["config"], indent=1) + "\n")
    for name, fams in plan.items():
        summary["sweeps"][name] = {"values": [v for v, _, _ in fams],
                                   "labels": [family_label(s, e) for _, s, e in fams]}
        for _, spec, eps in fams:
            label = family_label(spec, eps)
            if label in summary["families"]:
                continue
            run = run_family(spec, eps, cfg)
            write_family(run, out / "results", cfg.delta)
            summary["families"][label] = summarise(run, cfg.delta)
            if progress:
                print(f"theory bounds: {label} ({run.seconds:.1f} s)", file=sys.stderr)
    summary["violations"] = {
        check: sum(len(f["checks"].get(check, {}).get("violations", []))
                   for f in summary["families"].values())
        for check in dict.fromkeys(c for f in summary["families"].values() for c in f["checks"])}
    summary["seconds"] = round(time.perf_counter() - start, 2)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary
