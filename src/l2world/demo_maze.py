"""``l2world demo maze``: the paper's maze experiment (Sec. 4.2, Fig. 5-7), scaled to a CPU.

Stages, each resumed when re-run (a killed demo continues where it stopped):
1. data: a "many" set (many mazes) and a "few" set (4 mazes) of long trajectories and a "short"
   set (the many mazes, trajectories 10x shorter), all with the same number of frames; the
   unseen and seen evaluation sets of the many set and the seen set of the few set;
2. stage 1: one VAE on the many set (every model predicts in the same latent space);
3. the latent stores of the three training sets; 4. one `l2world-image` model per set;
5. evaluation of every model on every evaluation set with the horizon control (the model
   restarted w steps back, w in `restarts`), the context-shuffle diagnostic;
   `with_baselines`: the Dreamer RSSM and NWM (`models.dreamer`, `models.nwm`) trained on the
   many set with the same preset, steps and data, evaluated beside it;
6. the report (report.html) over all of it.

Plans: `cpu` runs on this 2-core machine in the top-down view (`envs.maze.topdown`, the CPU rung:
first-person frames showed no in-context learning at this budget, docs/results.md); `paper` is
the first-person version at a GPU's budget (the same code path; sizes in PLANS). `--scale`
multiplies the training-set frames and the training steps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

from l2world.data.maze import generate_maze
from l2world.data.maze_sets import custom_name, eval_name
from l2world.data.maze_topdown import generate_topdown
from l2world.errors import L2WorldError
from l2world.eval.diagnose.shuffle import ShuffleConfig, diagnose_shuffle
from l2world.eval.evaluate import evaluate
from l2world.config import build
from l2world.report.report import report
from l2world.train.config import build_run_config
from l2world.train.encode import encode_dataset
from l2world.train.trainer import train
from l2world.train.vae import train_vae
from l2world.train.vae_config import PRESETS as VAE_PRESETS
from l2world.train.vae_config import VAETrainConfig


class DemoError(L2WorldError, ValueError):
    """A bad demo plan or scale."""


@dataclass(frozen=True)
class MazeDemoPlan:
    view: str  # "topdown" (the CPU rung) or "first-person"
    maze_size: int  # grid side of every maze
    many_envs: int
    few_envs: int
    long_len: int  # steps per trajectory of the many and few sets
    short_len: int  # of the short set
    frames: int  # per training set
    resolution: int
    vae_preset: str
    vae_steps: int
    model_preset: str
    model_set: tuple[str, ...]  # overrides of the model preset (key=value)
    restarts: tuple[int, ...] = (1, 10, 100)  # the horizon control's w
    restart_from: int = 101  # positions t >= this get the control
    shuffle_contexts: tuple[int, ...] = (100, 500)


PLANS = {
    # Sized for ~60 min on this 2-core CPU from measured stage times (not yet timed end to end):
    # data ~1.5 min, VAE ~0.45 s/step quiet, encode ~2 min a set, maze-cpu ~2.2 s/step at 1
    # thread, evaluation ~2-3 min per model and set. At this budget the models do not learn in
    # context (docs/results.md, the top-down rung): the report says so beside the controls.
    "cpu": MazeDemoPlan("topdown", 9, 256, 4, 1000, 100, 256_000, 32, "cpu32", 1000, "maze-cpu",
                        ("max_steps=250", "warmup_steps=25", "ckpt_every=50")),
    # tests and smoke runs
    "tiny": MazeDemoPlan("topdown", 7, 4, 2, 40, 10, 320, 16, "tiny", 4, "maze-tiny", (),
                         restarts=(1, 10), restart_from=21, shuffle_contexts=(10, 20)),
    "paper": MazeDemoPlan("first-person", 15, 32_768, 128, 10_000, 1000, 320_000_000, 128,
                          "maze-paper", 0, "maze-paper", ()),
}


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


def demo_maze(out: str | Path = "demo-maze", plan: str = "cpu", scale: float = 1.0,
              overrides=(), seed: int = 0, workers: int = 2, threads: int = 1,
              with_baselines: bool = False, progress: bool = True) -> Path:
    if plan not in PLANS:
        raise DemoError(f"unknown maze demo plan {plan!r}; valid: {', '.join(PLANS)}")
    p = _scaled(PLANS[plan], scale)
    out = Path(out)
    t0 = time.perf_counter()

    def log(msg):
        print(f"[demo maze] {msg} ({time.perf_counter() - t0:.0f} s)", flush=True)

    gen = generate_topdown if p.view == "topdown" else generate_maze
    names = {"many": custom_name(p.many_envs, p.long_len, p.frames, p.maze_size),
             "few": custom_name(p.few_envs, p.long_len, p.frames, p.maze_size),
             "short": custom_name(p.many_envs, p.short_len, p.frames, p.maze_size)}
    evals = {"unseen": eval_name(names["many"], "unseen"),
             "seen-many": eval_name(names["many"], "seen"),
             "seen-few": eval_name(names["few"], "seen")}
    data = {k: gen(n, out / "data" / k, seed=seed, workers=workers, resolution=p.resolution,
                   progress=progress) for k, n in {**names, **evals}.items()}
    log("data ready")

    vae_set = [f"threads={threads}"] + ([f"max_steps={p.vae_steps}"] if p.vae_steps else [])
    vae = train_vae(build(VAETrainConfig, VAE_PRESETS, [p.vae_preset], vae_set), data["many"],
                    out / "vae", progress=progress)
    log("VAE trained")
    lat = {k: encode_dataset(vae, data[k], out / "latents" / k, progress=progress,
                             threads=threads) for k in names}
    log("latents encoded")

    cfg = build_run_config("l2world-image", [p.model_preset],
                           [f"optim.seed={seed}", f"threads={threads}", *p.model_set,
                            *overrides])
    runs = {}
    for k in names:
        runs[k] = train(cfg, lat[k], out / "runs" / k, progress=progress)
        log(f"trained {k}")
    baselines = {}
    for name in BASELINES if with_baselines else ():
        bcfg = build_run_config(name, [p.model_preset],
                                [f"optim.seed={seed}", f"threads={threads}", *p.model_set,
                                 *overrides])
        baselines[name] = train(bcfg, lat["many"], out / "runs" / f"{name}-many",
                                progress=progress)
        log(f"trained {name} on the many set")

    res = out / "results"
    for k, run in runs.items():
        for e in evals:
            if e == "seen-few" and k != "few" or e == "seen-many" and k == "few":
                continue  # each model's own seen set, and the unseen set for all
            evaluate(run, data[e], res, batch_size=16, restarts=p.restarts,
                     restart_t_min=p.restart_from, threads=threads, progress=progress)
    for run in baselines.values():
        for e in ("unseen", "seen-many"):
            evaluate(run, data[e], res, batch_size=16, restarts=p.restarts,
                     restart_t_min=p.restart_from, threads=threads, progress=progress)
    log("evaluated (with the horizon control)")
    shuffle = ShuffleConfig(contexts=p.shuffle_contexts, seed=seed)
    for k, e in (("many", "unseen"), ("few", "unseen"), ("few", "seen-few")):
        diagnose_shuffle(runs[k], data[e], res, shuffle, threads=threads)
    log("shuffle diagnostic done")
    md = report([res], out / "report")
    log(f"done; report: {md.with_suffix('.html')} (and {md})")
    return md.with_suffix(".html")
