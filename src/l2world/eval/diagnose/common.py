"""What every diagnostic shares: a run and an evaluation set opened through the world-model
protocol, batches of trajectories, the sign convention of a "loss", the statistics over
environments (``eval.stats``) and the results file.

A diagnostic's result is one JSON file per (diagnostic, run, dataset, checkpoint step, eval
seed), ``OUT/diagnose-<what>__<run>__<dataset>__step<NNNNNNN>__seed<S>.json``, written to a
temporary name and renamed when complete; its figures are drawn from it alone
(``report.diagnostics``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from l2world.data.format import ShardedDataset, read_json, write_json_atomic
from l2world.data.spec import DataSpec, env_table_of, spec_of
from l2world.errors import L2WorldError
from l2world.eval.metrics import metric_info, ranked
from l2world.eval.stats import mean_ci, per_env_mean
from l2world.models.base import WorldModel
from l2world.data.batches import gather, to_tensors
from l2world.runs import load_run

# the error of a replaced frame (predictive coding), in order of preference
ERROR_METRICS = ("pixel_mse", "mse", "latent_mse")
SPLITS = ((True, "seen"), (False, "unseen"))


class DiagnoseError(L2WorldError, ValueError):
    """A diagnostic setting out of range, or a run or set it cannot be applied to."""


@dataclass
class Opened:
    """A run's model and an evaluation set, ready to be streamed."""
    model: WorldModel
    meta: dict
    run: Path
    ds: ShardedDataset
    spec: DataSpec
    dataset: Path
    keys: list
    env_key: str | None
    train_ids: set

    @property
    def name(self) -> str:
        return self.run.name

    @property
    def step(self) -> int:
        return int(self.meta["checkpoint"]["step"])

    @property
    def length(self) -> int:
        """L, steps per trajectory."""
        return int(self.ds.manifest["config"]["traj_len"])

    def env_ids(self) -> np.ndarray:
        """The env of every trajectory [N] (the trajectory index where the set has none)."""
        if self.env_key is None:
            return np.arange(len(self.ds))
        return np.asarray(gather(self.ds, np.arange(len(self.ds)), None, 0,
                                 [self.env_key])[self.env_key])

    def batch(self, idx: np.ndarray, length: int | None = None) -> dict:
        """Trajectories ``idx``, the first ``length`` steps (all: None), as the model's
        prepared input tensors {key: [B, T, ...]}."""
        b = gather(self.ds, np.asarray(idx), None if length is None else np.zeros(len(idx),
                   np.int64), length or 0, self.keys)
        dev = next(self.model.parameters()).device
        return self.model.prepare_inputs(to_tensors(b, dev))

    def observation_keys(self, x: dict) -> list[str]:
        """The keys of x that carry o_t (not the action or episode marks)."""
        s = self.spec
        return [k for k in x if k not in (s.action_key, s.reset_key, s.terminated_key)]


def open_eval(run, dataset, checkpoint=None, device: str = "cpu", threads: int = 0,
              seed: int = 0) -> Opened:
    if threads > 0:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    run = Path(run)
    model, meta = load_run(run, checkpoint, device)
    ds = ShardedDataset(dataset)
    spec = spec_of(ds.manifest, f"{dataset}/manifest.json")
    keys = list(model.eval_keys(spec))
    env_key = env_table_of(ds.manifest, ds.root).key
    train_ids = set(read_json(run / "train_envs.json")["ids"])
    return Opened(model, meta, run, ds, spec, Path(dataset), keys, env_key, train_ids)


def pick_metric(metrics, metric: str | None = None, order=None) -> str:
    """``metric`` if the model has it, else the first of ``order`` (default: the metrics'
    ranks, ``eval.metrics``) that it has."""
    metrics, order = list(metrics), order or ranked()
    if metric is not None:
        if metric not in metrics:
            raise DiagnoseError(f"metric {metric!r} is not one of the model's: "
                                f"{', '.join(metrics)}")
        return metric
    found = [m for m in order if m in metrics]
    if not found:
        raise DiagnoseError(f"none of {', '.join(order)} among the model's metrics "
                            f"({', '.join(metrics)})")
    return found[0]


def loss(metric: str, intact, changed):
    """How much worse ``changed`` is than ``intact`` (positive = worse): intact - changed
    where higher is better (PSNR, SSIM), changed - intact for errors."""
    return metric_info(metric).loss(intact, changed)


def env_summary(env: np.ndarray, seen: np.ndarray, value: np.ndarray) -> dict:
    """{"seen"/"unseen": {mean, ci, n_envs, n}} of the finite values: each env's values
    averaged first, then the mean and 95 % t-interval over envs (``eval.stats``)."""
    env, seen, value = np.asarray(env), np.asarray(seen, bool), np.asarray(value, np.float64)
    ok = np.isfinite(value)
    out = {}
    for flag, name in SPLITS:
        sel = ok & (seen == flag)
        if sel.any():
            _, means = per_env_mean(env[sel], value[sel])
            mu, ci = mean_ci(means)
            out[name] = {"mean": mu, "ci": ci, "n_envs": int(len(means)), "n": int(sel.sum())}
    return out


def result_path(out, what: str, run: str, dataset: str, step: int, seed: int) -> Path:
    return Path(out) / f"diagnose-{what}__{run}__{dataset}__step{step:07d}__seed{seed}.json"


def header(what: str, o: Opened, seed: int, config: dict, command: str | None) -> dict:
    """The key and provenance fields every diagnostic result starts with."""
    return {"diagnostic": what, "run": o.name, "model_name": o.model.name,
            "train_set": o.meta["dataset"]["name"], "dataset": o.ds.manifest["name"],
            "dataset_path": str(o.dataset.resolve()), "step": o.step, "seed": int(seed),
            "checkpoint": o.meta["checkpoint"]["path"], "run_dir": str(o.run.resolve()),
            "config": config, "command": command}


def write_result(path: Path, payload: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, payload)
    return path


def tolist(a) -> list:
    """JSON-safe list of an array (NaN -> None)."""
    a = np.asarray(a, dtype=np.float64)
    return [None if not np.isfinite(v) else float(v) for v in a.ravel()]
