"""``l2world demo maze``: the paper's maze experiment (Sec. 4.2, Fig. 5-7), scaled to a CPU.

Stages (``experiments.runner``: one whose outputs are complete is skipped, evaluations and
diagnostics included, so a killed demo continues where it stopped):
1. data: a "many" set (many mazes) and a "few" set (4 mazes) of long trajectories and a "short"
   set (the many mazes, trajectories 10x shorter), all with the same number of frames; the
   unseen and seen evaluation sets of the many set and the seen set of the few set;
2. (frames only) stage 1: one VAE on the many set, so that every model predicts in the same
   latent space, and the latent stores of the three training sets;
3. one world model per training set (`l2world-raw` on the top-down cell vectors of the CPU
   plan, `l2world-image` on frames), all with the same steps and frames per step (the short
   set's batch holds long / short times as many trajectories), the plan's `jobs` of them at a
   time in their own processes (one torch thread each; `workers=1`: one after the other in
   this process);
4. evaluation of every model on the unseen set and on the few set's mazes (and the many set's
   on its own), with the horizon control (the model restarted w steps back, w in `restarts`);
   the context-shuffle diagnostic of the EL model (many, unseen) and the ER model (few, its
   own mazes), and the memory map of both on 4 unseen mazes alike in all but topology
   (the paper's appendix C); `with_baselines`: the Dreamer RSSM and NWM (`models.dreamer`, `models.nwm`)
   trained on the many set with the same preset, steps and data, evaluated beside it;
5. the report (report.html) over all of it, with the paper's findings checked one by one
   (`eval.findings`, from the `demo-maze.json` written beside the results) next to the
   controls.

Plans: `cpu` runs on this 2-core machine in the top-down view as raw cell colours
(`envs.maze.topdown`, the CPU rung: first-person frames and top-down frames through a VAE
showed no in-context learning at this budget, docs/results.md), 15 x 15 mazes seen through a
5 x 5 window, so that most of a maze is out of sight at any time; `paper` is the first-person
version at a GPU's budget (the same code path; sizes in PLANS). `--scale` multiplies the
training-set frames and the training steps.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, replace
from pathlib import Path

from l2world.config import build
from l2world.data.format import read_json
from l2world.data.maze import generate_maze
from l2world.data.maze_sets import custom_name, eval_name
from l2world.data.maze_topdown import generate_topdown
from l2world.errors import L2WorldError
from l2world.eval.diagnose.memory import MemoryConfig, diagnose_memory
from l2world.eval.diagnose.shuffle import ShuffleConfig, diagnose_shuffle
from l2world.eval.evaluate import evaluate
from l2world.eval.findings import write_roles
from l2world.experiments import outputs
from l2world.experiments.runner import Stage, run_stages
from l2world.report.report import report
from l2world.report.strips import StripsConfig, strips
from l2world.run_config import build_run_config
from l2world.train.encode import encode_dataset
from l2world.train.trainer import train
from l2world.train.vae import train_vae
from l2world.train.vae_config import PRESETS as VAE_PRESETS
from l2world.train.vae_config import VAETrainConfig


class DemoError(L2WorldError, ValueError):
    """A bad demo plan or scale."""


@dataclass(frozen=True, kw_only=True)
class MazeDemoPlan:
    view: str  # "topdown-raw" (the CPU rung), "topdown" (frames) or "first-person"
    maze_size: int  # grid side of every maze
    many_envs: int
    few_envs: int
    long_len: int  # steps per trajectory of the many and few sets
    short_len: int  # of the short set
    frames: int  # per training set
    resolution: int
    vae_preset: str  # frames only
    vae_steps: int
    model: str  # the world model trained on each set
    model_presets: tuple[str, ...]
    model_set: tuple[str, ...]  # overrides of the model preset (key=value)
    window: int = 8  # top-down views: cells per side of the window
    frame_store: str = "raw"  # first-person: how frames are stored (data.frame_store)
    restarts: tuple[int, ...] = (1, 10, 100)  # the horizon control's w
    restart_from: int = 101  # positions t >= this get the control
    shuffle_contexts: tuple[int, ...] = (100, 500)
    eval_batch: int = 16
    strips: StripsConfig = StripsConfig(t=(1, 100, 900), k=8, n=2, search=16)
    jobs: int = 3  # stage processes at once: the three models train side by side
    # lever overrides of model_set that the ablation run ("plain": the many set, the same
    # budget, without them) goes without; () = no ablation run
    ablation: tuple[str, ...] = ()


PLANS = {
    # <= 60 min on this 2-core CPU (timed from nothing in docs/results.md, "l2world demo
    # maze"): data ~1.5 min, then the models side by side at 1 thread each (batch 16 x 1000
    # steps, or 160 x 100 for the short set: the same frames per step), evaluations and
    # diagnostics as the models finish. L2World with the recall head (models/recall.py: GSA
    # alone does not learn to recall at this budget, docs/results.md "Maze memory"), and the
    # same model without it as the ablation.
    "cpu": MazeDemoPlan(view="topdown-raw", maze_size=15, many_envs=256, few_envs=4,
                        long_len=1000, short_len=100, frames=256_000, resolution=5,
                        vae_preset="", vae_steps=0, model="l2world-raw",
                        model_presets=("maze-raw-cpu",),
                        model_set=("max_steps=400", "ckpt_every=100", "recall_head=true"),
                        window=5, ablation=("recall_head=true",)),
    # tests and smoke runs
    "tiny": MazeDemoPlan(view="topdown-raw", maze_size=7, many_envs=4, few_envs=2, long_len=40,
                         short_len=10, frames=320, resolution=5, vae_preset="", vae_steps=0,
                         model="l2world-raw", model_presets=("tiny",),
                         model_set=("seq_len=0", "segment_len=20", "max_steps=4",
                                    "recall_head=true"),
                         window=5, ablation=("recall_head=true",), restarts=(1, 10),
                         restart_from=21, shuffle_contexts=(10, 20),
                         strips=StripsConfig(t=(1, 20), k=4, n=2, search=4)),
    # the same in frames through a VAE (the rung below the paper's view; tests and probes)
    "tiny-frames": MazeDemoPlan(view="topdown", maze_size=7, many_envs=4, few_envs=2,
                                long_len=40, short_len=10, frames=320, resolution=16,
                                vae_preset="tiny", vae_steps=4, model="l2world-image",
                                model_presets=("maze-tiny",), model_set=(), restarts=(1, 10),
                                restart_from=21, shuffle_contexts=(10, 20),
                                strips=StripsConfig(t=(1, 20), k=4, n=2, search=4)),
    "paper": MazeDemoPlan(view="first-person", maze_size=15, many_envs=32_768, few_envs=128,
                          long_len=10_000, short_len=1000, frames=320_000_000, resolution=128,
                          vae_preset="maze-paper", vae_steps=0, model="l2world-image",
                          model_presets=("maze-paper",), model_set=(),
                          frame_store="zstd"),  # 15.7 TB raw per set, ~4x less stored
}
NOT_SHOWN_NOTE = ("This is the CPU rung (docs/results.md: why, and what was tried); the "
                  "larger preset, `l2world demo maze --plan paper` (first-person 128 x 128 "
                  "frames, 32K mazes, the paper's model size), is the one to run on a GPU.")


def _scaled(plan: MazeDemoPlan, scale: float) -> MazeDemoPlan:
    if not scale > 0:
        raise DemoError(f"--scale must be > 0, got {scale}")
    if scale == 1:
        return plan
    frames = max(plan.many_envs * plan.long_len, round(plan.frames * scale))
    sets = []
    for kv in plan.model_set:
        k, v = kv.split("=", 1)
        sets.append(f"{k}={max(1, round(int(v) * scale))}" if k == "max_steps" else kv)
    return replace(plan, frames=frames, model_set=tuple(sets),
                   vae_steps=max(1, round(plan.vae_steps * scale)) if plan.vae_steps else 0)


BASELINES = ("dreamer", "nwm")  # trained on the many set with the same preset and budget
SHUFFLES = {"many": ("unseen",), "few": ("seen-few", "unseen")}  # run -> shuffle diagnostic sets


def set_names(p: MazeDemoPlan) -> tuple[dict[str, str], dict[str, str]]:
    """The plan's training sets and evaluation sets by role."""
    names = {"many": custom_name(p.many_envs, p.long_len, p.frames, p.maze_size),
             "few": custom_name(p.few_envs, p.long_len, p.frames, p.maze_size),
             "short": custom_name(p.many_envs, p.short_len, p.frames, p.maze_size)}
    evals = {"unseen": eval_name(names["many"], "unseen"),
             "seen-many": eval_name(names["many"], "seen"),
             "seen-few": eval_name(names["few"], "seen"),
             "homogeneous": eval_name(names["many"], "homogeneous")}
    return names, evals


def demo_runs(p: MazeDemoPlan, with_baselines: bool = False) -> dict[str, tuple]:
    """The plan's runs: {run: (model, training set role, run_config keywords)}."""
    runs = {k: (p.model, k, {"short": k == "short"}) for k in ("many", "few", "short")}
    if p.ablation:
        runs["plain"] = (p.model, "many", {"plain": True})
    for name in BASELINES if with_baselines else ():  # the levers are L2World's options
        runs[f"{name}-many"] = (name, "many", {"plain": True})
    return runs


def run_config(p: MazeDemoPlan, model: str, short: bool = False, seed: int = 0,
               threads: int = 1, overrides=(), plain: bool = False):
    """``plain``: the ablation run, the plan's model_set without its ``ablation`` levers."""
    model_set = [kv for kv in p.model_set if not (plain and kv in p.ablation)]
    cfg = build_run_config(model, list(p.model_presets),
                           [f"optim.seed={seed}", f"threads={threads}", *model_set,
                            *overrides])
    if not short:
        return cfg
    # the same frames per step as the long runs: batch x (long / short) short trajectories
    # (the same steps then mean the same training frames for every model)
    b = cfg.optim.batch_size * p.long_len // p.short_len
    return replace(cfg, optim=replace(cfg.optim, batch_size=b))


def scored_sets(run: str) -> tuple[str, ...]:
    """The evaluation sets a run is scored on: the unseen mazes and the few set's mazes for all
    (finding 4 compares them there), the many set's seen mazes for the runs trained on them;
    the ablation run ("plain") on the unseen mazes only."""
    if run == "plain":
        return ("unseen",)
    return ("unseen", "seen-few") + (("seen-many",) if run != "few" else ())


def _strips_done(out: Path, dataset: Path) -> bool:
    """The prediction strips on ``dataset`` are written (once: kept when re-run)."""
    return (out / f"strips__{read_json(Path(dataset) / 'manifest.json')['name']}.json").is_file()


def demo_maze(out: str | Path = "demo-maze", plan: str = "cpu", scale: float = 1.0,
              overrides=(), seed: int = 0, workers: int = 2, threads: int = 1,
              with_baselines: bool = False, progress: bool = True) -> Path:
    if plan not in PLANS:
        raise DemoError(f"unknown maze demo plan {plan!r}; valid: {', '.join(PLANS)}")
    p = _scaled(PLANS[plan], scale)
    out = Path(out)
    from l2world.plan_resources import check_disk, plan_stages  # refused before any stage
    check_disk(plan_stages(plan, scale, overrides, seed, workers, threads, with_baselines,
                           timing=False)[0], out)
    t0 = time.perf_counter()

    def log(msg):
        print(f"[demo maze] {msg} ({time.perf_counter() - t0:.0f} s)", flush=True)

    names, evals = set_names(p)
    data = {k: out / "data" / k for k in {**names, **evals}}
    stages = _data_stages(p, names, evals, data, out, seed, workers, threads, progress)
    if p.view == "topdown-raw":  # raw vectors: the model reads the cells, no VAE between
        lat = {k: (data[k], f"data {k}") for k in names}
    else:
        lat = {k: (out / "latents" / k, f"latents {k}") for k in names}
    config = functools.partial(run_config, p, seed=seed, threads=threads,
                               overrides=overrides)
    runs = {k: (out / "runs" / k, config(model, **kw), *lat[role])
            for k, (model, role, kw) in demo_runs(p, with_baselines).items()}
    res = out / "results"
    stages += _model_stages(p, runs, names, data, res, seed, threads, progress)
    roles = {"plan": plan, "scale": scale, "view": p.view, "late": p.restart_from,
             "runs": {k: k for k in runs if k in (*names, "plain")},
             "ablation": list(p.ablation), "eval_sets": {e: n for e, n in evals.items()},
             "note": NOT_SHOWN_NOTE if plan != "paper" else ""}
    page = out / "report" / "report.html"
    # the report comes last, redone when a results file is newer than its page
    stages.append(Stage("report", _report_stage, (res, roles, out / "report"),
                        inputs=tuple(s.name for s in stages),
                        outputs=(outputs.report(page, [res]),), here=True))
    run_stages(stages, p.jobs if workers > 1 else 1, log, progress)
    log(f"done; report: {page} (and {page.with_suffix('.md')})")
    return page


def _report_stage(res: Path, roles: dict, out: Path) -> Path:
    """The findings' roles (which run is many, few, short ...) beside the results, then the
    report over them."""
    write_roles(res, roles)
    return report([res], out)


def _data_stages(p: MazeDemoPlan, names: dict, evals: dict, data: dict, out: Path, seed: int,
                 workers: int, threads: int, progress: bool) -> list[Stage]:
    """The sets (each with its own pool of ``workers``), and for frames the VAE on the many
    set and the latent stores of the training sets."""
    if p.view.startswith("topdown"):
        gen = functools.partial(generate_topdown, view=p.view, window=p.window)
    else:
        gen = functools.partial(generate_maze, frame_store=p.frame_store)
    kw = dict(seed=seed, workers=workers, progress=progress,
              resolution=None if p.view == "topdown-raw" else p.resolution)
    stages = [Stage(f"data {k}", gen, (n, data[k]), kw, outputs=(outputs.dataset(data[k]),),
                    here=True) for k, n in {**names, **evals}.items()]
    if p.view == "topdown-raw":
        return stages
    vae_set = [f"threads={threads}"] + ([f"max_steps={p.vae_steps}"] if p.vae_steps else [])
    vae = out / "vae"
    stages.append(Stage("vae", train_vae, (build(VAETrainConfig, VAE_PRESETS, [p.vae_preset],
                                                 vae_set), data["many"], vae),
                        {"progress": progress}, ("data many",), (outputs.vae_trained(vae),),
                        here=True))
    for k in names:
        lat = out / "latents" / k
        stages.append(Stage(f"latents {k}", encode_dataset, (vae, data[k], lat),
                            {"progress": progress, "threads": threads}, ("vae", f"data {k}"),
                            (outputs.dataset(lat),), here=True))
    return stages


def _model_stages(p: MazeDemoPlan, runs: dict, names: dict, data: dict, res: Path, seed: int,
                  threads: int, progress: bool) -> list[Stage]:
    """Every run's training, the prediction strips of the three models side by side, and each
    run's evaluations and diagnostics once it is trained."""
    stages = [Stage(f"train {k}", train, (cfg, d, run_dir), {"progress": progress}, (src,),
                    (outputs.trained(run_dir, cfg.optim, d),),
                    steps=(run_dir, cfg.optim.max_steps))
              for k, (run_dir, cfg, d, src) in runs.items()]
    unseen = data["unseen"]
    stages.append(Stage("prediction strips", strips, ([runs[k][0] for k in names], unseen,
                                                       res / "strips", p.strips),
                        inputs=(*(f"train {k}" for k in names), "data unseen"),
                        outputs=(outputs.Output(res / "strips", functools.partial(
                            _strips_done, res / "strips", unseen)),)))
    ev = dict(batch_size=p.eval_batch, restarts=p.restarts, restart_t_min=p.restart_from,
              threads=threads, progress=progress)
    shuffle, memory = ShuffleConfig(contexts=p.shuffle_contexts, seed=seed), MemoryConfig(seed=seed)
    for k, (run_dir, *_) in runs.items():
        for e in scored_sets(k):
            stages.append(Stage(f"evaluate {k} on {e}", evaluate, (run_dir, data[e], res), ev,
                                (f"train {k}", f"data {e}"),
                                (outputs.evaluated(res, run_dir, data[e]),)))
        for e in SHUFFLES.get(k, ()):
            stages.append(Stage(f"shuffle diagnostic of {k} on {e}", diagnose_shuffle,
                                (run_dir, data[e], res, shuffle), {"threads": threads},
                                (f"train {k}", f"data {e}"),
                                (outputs.diagnosed(res, "shuffle", run_dir, data[e], seed),)))
        if k in SHUFFLES:  # the memory map on 4 mazes alike in all but topology
            h = data["homogeneous"]
            stages.append(Stage(f"memory map of {k}", diagnose_memory,
                                (run_dir, h, res, memory), {"threads": threads},
                                (f"train {k}", "data homogeneous"),
                                (outputs.diagnosed(res, "memory-map", run_dir, h, seed),)))
    return stages
