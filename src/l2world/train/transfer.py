"""``l2world transfer``: the paper's transfer study, maze -> a new visual domain (MiniWorld here).

paper: pre-train on mazes, fine-tune on ProcTHOR with a new VAE and the transition model
initialised from the maze run; here: MiniWorld (docs/miniworld.md), because ai2thor downloads a
Unity build at run time. Stages (``experiments.runner``), each skipped when its declared
output is complete, evaluations and the summary included, so that the same command resumes a
killed study (``OUT/``); a stage whose input stage was redone after it (its output deleted, a
newer file there) is redone too:

1. ``vae/``: train-vae on the new domain's frames, with the maze run's VAE architecture (so
   that the latent size, and with it the transition model's input, matches);
2. ``latents/``: the training set encoded; ``data/f<P>/``: its first P % of trajectories;
3. ``runs/pretrained-f<P>/`` (``optim.init_from`` = the maze run: a new action encoder, since
   MiniWorld has 3 actions and the mazes 17) and ``runs/scratch-f<P>/``, the same model config
   as the maze run, the same step budget;
4. ``results/``: ``l2world evaluate`` of every run on every eval set (unseen first);
5. ``report/`` (``l2world report results/``) and ``transfer.md`` / ``transfer.json``: one-step
   PSNR early (t <= 10) and late (second half) per run, mean and 95 % CI over trajectories.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from l2world.config import ConfigError, build
from l2world.data.format import (FORMAT, ShardedDataset, begin_dataset, read_json,
                                 write_json_atomic, write_shard)
from l2world.data.spec import env_table_of, spec_of
from l2world.data.writer import write_manifest
from l2world.errors import L2WorldError


@dataclass(frozen=True, kw_only=True)
class TransferConfig:
    fractions: tuple[float, ...] = (0.1, 0.3, 1.0)  # of the training set's trajectories
    vae_preset: str = "cpu32"  # train-vae preset for the optimisation (architecture: maze run's)
    vae_steps: int = 800  # train-vae steps on the new domain
    steps: int = 200  # optimizer steps of every world-model run, pre-trained and scratch alike
    batch_size: int = 4
    lr: float = 1e-3
    lr_final: float = 1e-4
    warmup_steps: int = 30
    seed: int = 0  # optim.seed of every run (init of the scratch runs and the new encoder)
    contexts: tuple[int, ...] = (1, 10, 100)  # evaluate: fork points T (k > 1)
    horizons: tuple[int, ...] = (1, 2, 4, 8)  # evaluate: k
    early_t: int = 10  # summary: "early" = one-step PSNR at t <= early_t
    threads: int = 1  # torch threads (1: the fastest on this busy 2-core machine)

    def __post_init__(self):
        for key in ("fractions", "contexts", "horizons"):
            object.__setattr__(self, key, tuple(getattr(self, key)))
        if not self.fractions or not all(0 < f <= 1 for f in self.fractions):
            raise ConfigError(f"transfer.fractions must lie in (0, 1], got {self.fractions}")
        for key in ("vae_steps", "steps", "batch_size", "early_t"):
            if getattr(self, key) < 1:
                raise ConfigError(f"transfer.{key} must be >= 1, got {getattr(self, key)}")


PRESETS: dict[str, dict] = {
    # this project's 2-core CPU: ~1 hour with the data (docs/miniworld.md has the measurements)
    "cpu": {},
    # tests: minutes become seconds
    "tiny": {"fractions": (0.5, 1.0), "vae_preset": "tiny", "vae_steps": 3, "steps": 2,
             "batch_size": 2, "warmup_steps": 1, "contexts": (1, 4), "horizons": (1, 2),
             "early_t": 2},
}


class TransferError(L2WorldError):
    """A maze run or data set that the transfer study cannot use as given."""


def _percent(f: float) -> str:
    return f"f{round(100 * f):03d}"


def _vae_config(cfg: TransferConfig, maze_meta: dict, train_set: Path):
    """The train-vae config of the new domain: the maze run's VAE architecture, the
    ``vae_preset`` optimisation; refused before any stage if the maze run cannot be used."""
    from l2world.train.vae_config import PRESETS as VAE_PRESETS
    from l2world.train.vae_config import VAETrainConfig
    vae = maze_meta["spec"].get("extra", {}).get("vae")
    if not vae:
        raise TransferError("--maze-run: not an image world model (its spec names no VAE)")
    arch = dict(vae["config"])
    res = spec_of(ShardedDataset(train_set).manifest).obs_shape[0]
    if arch["resolution"] != res:
        raise TransferError(f"--train holds {res}x{res} frames, the maze run's VAE encodes "
                            f"{arch['resolution']}x{arch['resolution']}; generate the new "
                            f"domain with --resolution {arch['resolution']}")
    arch["channels"] = tuple(arch["channels"])
    return build(VAETrainConfig, VAE_PRESETS, [cfg.vae_preset],
                 {**arch, "max_steps": cfg.vae_steps, "seed": cfg.seed, "threads": cfg.threads})


def subset(src: Path, frac: float, out: Path) -> Path:
    """The first ceil(frac * N) trajectories of dataset ``src`` as a dataset in ``out`` (its
    env table, tasks.json for mazes, lists only the envs those trajectories visit)."""
    ds = ShardedDataset(src)
    n = max(1, math.ceil(frac * len(ds)))
    request = {"format": FORMAT, "kind": ds.manifest["kind"], "name": ds.manifest["name"],
               "subset_of": str(src.resolve()), "n_trajectories": n}
    if begin_dataset(out, request):
        return out
    entries, left = [], n
    for i, shard in enumerate(ds.shards):
        if left <= 0:
            break
        k = min(left, shard.n)
        entries.append(write_shard(out, i, {key: np.asarray(shard.arrays[key][:k])
                                            for key in shard.arrays}))
        left -= k
    envs = env_table_of(ds.manifest, src)
    ids = set(ds.column(envs.key)[:n].tolist()) if envs.key else set()
    if envs.file is not None and (src / envs.file).exists():
        table = read_json(src / envs.file)
        table[envs.rows] = [t for t in table[envs.rows] if t[envs.id] in ids]
        write_json_atomic(out / envs.file, table)
    manifest = dict(ds.manifest, shards=entries, subset={"of": str(src.resolve()),
                                                          "fraction": frac, "n_trajectories": n})
    manifest["config"] = dict(manifest["config"], n_trajectories=n,
                              n_envs=len(ids))
    return write_manifest(out, manifest)


def _run_config(cfg: TransferConfig, maze_meta: dict, init_from: str, traj_len: int):
    from l2world.run_config import run_config_from_dict
    rc = run_config_from_dict(maze_meta["run"])
    seq = rc.data.seq_len if 0 < rc.data.seq_len <= traj_len else 0
    seg = rc.data.segment_len if rc.data.segment_len < (seq or traj_len) else 0
    return dataclasses.replace(
        rc, data=dataclasses.replace(rc.data, seq_len=seq, segment_len=seg),
        optim=dataclasses.replace(rc.optim, max_steps=cfg.steps, batch_size=cfg.batch_size,
                                  lr=cfg.lr, lr_final=cfg.lr_final, init_from=init_from,
                                  warmup_steps=cfg.warmup_steps, seed=cfg.seed),
        runtime=dataclasses.replace(rc.runtime, threads=cfg.threads, device="cpu",
                                    ckpt_every=max(1, cfg.steps // 4), keep_every=0))


def _cleared(path: Path, marker: Path, inputs) -> Path:
    """Remove ``path`` (a dataset or run of this study) if ``marker`` in it is older than one
    of ``inputs``: its input stage was redone since, so it is made again, not resumed."""
    from l2world.experiments.outputs import older
    if older(marker, inputs):
        shutil.rmtree(path)
    return path


def _encode(vae: Path, train_set: Path, latents: Path, threads: int) -> Path:
    from l2world.train.encode import encode_dataset
    _cleared(latents, latents / "manifest.json", [vae / "ckpt.pt"])
    return encode_dataset(vae, train_set, latents, progress=False, threads=threads)


def _subset(latents: Path, frac: float, data: Path) -> Path:
    return subset(latents, frac, _cleared(data, data / "manifest.json",
                                          [latents / "manifest.json"]))


def _train(cfg: TransferConfig, maze_meta: dict, init: str, data: Path, run: Path,
           train, progress: bool) -> Path:
    """One world-model run on ``data`` (its trajectory length is known once it is written)."""
    _cleared(run, run / "ckpt.pt", [data / "manifest.json"])
    traj_len = int(ShardedDataset(data).manifest["config"]["traj_len"])
    return train(_run_config(cfg, maze_meta, init, traj_len), data, run, progress=progress)


def run_transfer(cfg: TransferConfig, maze_run: str | Path, train_set: str | Path,
                 eval_sets: list, out: str | Path, progress: bool = True) -> Path:
    """The whole study into ``out`` (resumable: ``experiments.runner``, every stage skipped
    when its output is complete, and redone when an input stage was redone after it); returns
    the path of ``transfer.json``."""
    from l2world.eval.evaluate import evaluate, results_path
    from l2world.experiments import outputs
    from l2world.experiments.runner import Output, Stage, run_stages
    from l2world.train.trainer import train
    from l2world.train.vae import train_vae
    maze_run, train_set, out = Path(maze_run), Path(train_set), Path(out)
    if not (maze_run / "config.json").exists():
        raise TransferError(f"--maze-run {maze_run}: not an l2world run (no config.json)")
    maze_meta = read_json(maze_run / "config.json")
    if not eval_sets:
        raise TransferError("--eval: give at least one evaluation set (the unseen one first)")
    eval_sets = [Path(e) for e in eval_sets]
    vcfg = _vae_config(cfg, maze_meta, train_set)
    out.mkdir(parents=True, exist_ok=True)
    vae, latents, results = out / "vae", out / "latents", out / "results"
    stages = [Stage("vae", train_vae, (vcfg, train_set, vae), {"progress": False},
                    outputs=(outputs.vae_trained(vae),)),
              Stage("latents", _encode, (vae, train_set, latents, cfg.threads), inputs=("vae",),
                    outputs=(outputs.newer(outputs.dataset(latents), latents / "manifest.json",
                                           [vae / "ckpt.pt"]),))]
    runs, evals = [], []
    for f in cfg.fractions:
        data = out / "data" / _percent(f)
        stages.append(Stage(f"subset {_percent(f)}", _subset, (latents, f, data),
                            inputs=("latents",), outputs=(outputs.newer(
                                outputs.dataset(data), data / "manifest.json",
                                [latents / "manifest.json"]),)))
        for kind, init in (("pretrained", str(maze_run.resolve())), ("scratch", "")):
            run = out / "runs" / f"{kind}-{_percent(f)}"
            runs.append({"run": run, "init": kind, "fraction": f, "data": data})
            stages.append(Stage(f"train {run.name}", _train,
                                (cfg, maze_meta, init, data, run, train, progress),
                                inputs=(f"subset {_percent(f)}",), outputs=(outputs.newer(
                                    outputs.at_step(run, cfg.steps), run / "ckpt.pt",
                                    [data / "manifest.json"]),)))
    for r in runs:
        run = r["run"]
        for ds in eval_sets:
            name = ShardedDataset(ds).manifest["name"]
            done = results_path(results, run.name, name, cfg.steps, 0).with_suffix(".json")
            evals.append(done)
            stages.append(Stage(f"evaluate {run.name} on {name}", evaluate, (run, ds, results),
                                dict(batch_size=64, progress=False, threads=cfg.threads,
                                     contexts=cfg.contexts, horizons=cfg.horizons),
                                inputs=(f"train {run.name}",), outputs=(outputs.newer(
                                    outputs.file(done), done, [run / "ckpt.pt"]),)))
    inputs = _inputs(cfg, maze_run, train_set, eval_sets)
    stages.append(Stage("summary", _summary, (inputs, runs, results, out),
                        inputs=tuple(s.name for s in stages if s.name.startswith("evaluate ")),
                        outputs=(Output(out / "transfer.json", functools.partial(
                            _summarised, out, inputs, evals)),)))
    run_stages(stages, jobs=1, threads=None, progress=progress,
               log=lambda m: print(f"transfer: {m}", flush=True) if progress else None)
    return out / "transfer.json"


def _inputs(cfg: TransferConfig, maze_run: Path, train_set: Path, eval_sets: list) -> dict:
    """What ``transfer.json`` records of the study's inputs (its summary is of these)."""
    return {"maze_run": str(maze_run.resolve()), "train_set": str(train_set.resolve()),
            "eval_sets": [str(Path(e).resolve()) for e in eval_sets],
            "config": dataclasses.asdict(cfg)}


def _summary(inputs: dict, runs: list[dict], results: Path, out: Path) -> Path:
    """``report/`` over the results, then ``transfer.json``, ``transfer.png`` and, last,
    ``transfer.md``."""
    from l2world.report.report import report
    report([results], out / "report")
    rows = [{"run": str(r["run"]), "init": r["init"], "fraction": r["fraction"],
             "n_trajectories": len(ShardedDataset(r["data"]))} for r in runs]
    summary = {**inputs, "runs": rows, "summary": summarise(results, inputs["config"]["early_t"])}
    write_json_atomic(out / "transfer.json", summary)
    plot_transfer(summary, out / "transfer.png")
    (out / "transfer.md").write_text(summary_markdown(summary))
    return out / "transfer.json"


def _summarised(out: Path, inputs: dict, evals: list[Path]) -> bool:
    """The summary is written (``transfer.md`` last), of these inputs, after every
    evaluation."""
    from l2world.experiments.outputs import older
    files = [out / "transfer.json", out / "transfer.png", out / "transfer.md",
             out / "report" / "report.md"]
    if not all(f.is_file() for f in files) or older(out / "transfer.md", evals):
        return False
    recorded = read_json(out / "transfer.json")
    return {k: recorded.get(k) for k in inputs} == json.loads(json.dumps(inputs))


def plot_transfer(s: dict, path: Path) -> Path:
    """Late one-step PSNR of pre-trained and scratch runs against the fraction of the
    new-domain data, one panel per eval set, 95 % CI bars (the study's headline figure)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    runs = s["summary"]["runs"]
    sets = sorted({r["dataset"] for r in runs})
    fig, axes = plt.subplots(1, len(sets), figsize=(5 * len(sets), 3.6), squeeze=False)
    for ax, d in zip(axes[0], sets):
        for kind, colour in (("pretrained", "tab:blue"), ("scratch", "tab:red")):
            rows = sorted((float(r["model"].split("-f", 1)[1]), r) for r in runs
                          if r["dataset"] == d and r["model"].startswith(kind + "-"))
            if rows:
                x = [f for f, _ in rows]
                ax.errorbar(x, [r["late"] for _, r in rows], [r["late_ci"] for _, r in rows],
                            marker="o", capsize=3, color=colour, label=kind)
        ax.set_xscale("log")
        ax.set_xticks(x, [f"{v:g} %" for v in x])
        ax.set_xlabel("new-domain training data (% of the set)")
        ax.set_ylabel("one-step PSNR, late (dB)")
        ax.set_title(d, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("Transfer: maze pre-trained vs scratch (mean, 95 % CI over trajectories)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _per_trajectory(res: dict, sel: np.ndarray, early_t: int) -> dict[str, np.ndarray]:
    """{early, late, gain}: per trajectory (sorted by index) mean one-step PSNR at t <= early_t,
    at t > T / 2, and late - early."""
    t, traj, v = res["t"][sel], res["trajectory"][sel], res["value"][sel]
    half = t.max() / 2
    ids = np.unique(traj)
    early = np.array([v[(traj == j) & (t <= early_t)].mean() for j in ids])
    late = np.array([v[(traj == j) & (t > half)].mean() for j in ids])
    return {"early": early, "late": late, "gain": late - early}


def summarise(results: Path, early_t: int) -> dict[str, list[dict]]:
    """``runs``: per (run, eval set) one-step PSNR early (t <= early_t), late (t > T / 2) and the
    gain; ``paired``: pretrained minus scratch per fraction and eval set, trajectory by
    trajectory (the same trajectories), with how many trajectories the pre-trained run wins.
    Means and 95 % t-interval half-widths over trajectories."""
    from l2world.eval.results import read_results, result_files
    from l2world.eval.stats import mean_ci
    res = read_results(result_files([results]))
    one = (res["metric"] == "psnr") & (res["k"] == 1)
    per = {}
    for model, ds in sorted({(m, d) for m, d in zip(res["model"][one], res["dataset"][one])}):
        sel = one & (res["model"] == model) & (res["dataset"] == ds)
        per[str(model), str(ds)] = _per_trajectory(res, sel, early_t)

    def stats(row: dict, x: dict) -> dict:
        for w, v in x.items():
            row[w], row[f"{w}_ci"] = (round(float(y), 3) for y in mean_ci(v))
        return row

    runs = [stats({"model": m, "dataset": d, "n_trajectories": len(x["early"])}, x)
            for (m, d), x in per.items()]
    paired = []
    for (m, d), x in per.items():
        other = (m.replace("pretrained-", "scratch-", 1), d)
        if m.startswith("pretrained-") and other in per:
            diff = {w: x[w] - per[other][w] for w in x}
            paired.append(stats({"fraction": m.split("-", 1)[1], "dataset": d,
                                 "pretrained_wins_late": int((diff["late"] > 0).sum()),
                                 "n_trajectories": len(diff["late"])}, diff))
    return {"runs": runs, "paired": paired}


def summary_markdown(s: dict) -> str:
    lines = ["# Transfer: maze -> MiniWorld", "",
             f"maze run: `{s['maze_run']}`; training set: `{s['train_set']}`", "",
             "One-step PSNR (dB), mean +- 95 % CI over trajectories; early: t <= "
             f"{s['config']['early_t']}, late: second half of the trajectory.", "",
             "| run | eval set | trajectories | early | late | late - early |",
             "|---|---|---|---|---|---|"]
    ci = lambda r, w: f"{r[w]:.2f} +- {r[w + '_ci']:.2f}"  # noqa: E731
    for r in s["summary"]["runs"]:
        lines.append(f"| {r['model']} | {r['dataset']} | {r['n_trajectories']} | "
                     f"{ci(r, 'early')} | {ci(r, 'late')} | {ci(r, 'gain')} |")
    lines += ["", "![pre-trained vs scratch](transfer.png)", "",
              "Pre-trained minus scratch, paired by trajectory (dB):", "",
              "| data | eval set | early | late | late - early | pre-trained better (late) |",
              "|---|---|---|---|---|---|"]
    for r in s["summary"]["paired"]:
        lines.append(f"| {r['fraction']} | {r['dataset']} | {ci(r, 'early')} | {ci(r, 'late')} "
                     f"| {ci(r, 'gain')} | {r['pretrained_wins_late']} / "
                     f"{r['n_trajectories']} |")
    return "\n".join(lines) + "\n"


def _cli(a: argparse.Namespace) -> None:
    presets = [p for item in a.preset for p in item.split(",") if p]
    cfg = build(TransferConfig, PRESETS, presets, a.set)
    path = run_transfer(cfg, a.maze_run, a.train, a.eval, a.out, progress=not a.no_progress)
    print(f"transfer ready: {path} (report: {Path(a.out) / 'report'})")


def add_parser(subparsers) -> None:
    t = subparsers.add_parser("transfer", help="maze -> MiniWorld: new VAE, fine-tune vs "
                              "scratch over data fractions, evaluate, report")
    t.add_argument("--maze-run", required=True, metavar="RUN", help="a trained maze image run")
    t.add_argument("--train", required=True, metavar="DIR", help="new-domain frame set")
    t.add_argument("--eval", required=True, nargs="+", metavar="EVALDIR",
                   help="new-domain evaluation sets (unseen, and seen if wanted)")
    t.add_argument("--out", required=True, metavar="DIR", help="study directory (resumes)")
    t.add_argument("--preset", nargs="+", default=["cpu"], help=f"{', '.join(PRESETS)}")
    t.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="override TransferConfig fields (tuples as JSON lists)")
    t.add_argument("--no-progress", action="store_true", help="no progress bars")
    t.set_defaults(func=_cli)
