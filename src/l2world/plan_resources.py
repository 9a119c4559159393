"""The resource plan of ``l2world demo maze`` (``--dry-run``), and its disk check.

Per stage of a plan (generate each set; VAE and encoding for frame plans; train each run;
evaluate each run on each set; diagnostics; report): frames, bytes on disk (raw, and as
stored), peak RAM, GPU memory for the chosen batch (GPU stages) and time, from measured
throughputs scaled to the plan. Every figure carries its source (a key of docs/bench/plan.json,
a table of docs/benchmarks.md, or an assumption named as one). How each column is obtained:

- **disk**: the byte layout of each store (``data.maze``, ``data.maze_topdown``,
  ``train.encode``: per-step and per-trajectory arrays, npy headers, checksums, manifests,
  tasks.json) at the plan's sizes; runs: one ``ckpt.pt`` (weights + AdamW moments: 12 bytes per
  parameter, counted on the meta device). "As stored" equals raw: the demo writes raw .npy
  shards.
- **time**: generation from frames/s per worker (docs/bench/plan.json) times the workers;
  training, evaluation and diagnostics from FLOPs per token, counted by torch's
  ``FlopCounterMode`` on one short forward + backward of the plan's model (layers 1 and 2,
  extrapolated to L, for models over 5M parameters), divided by the device's effective FLOP/s:
  on the CPU the counted FLOPs of the cpu plan's measured training step over its seconds; on a
  GPU an assumed utilisation of the H100's bf16 peak (no GPU has run in this project).
- **RAM / GPU memory**: parameters x 16 bytes (weights, gradients, AdamW moments), the saved
  activations of that forward (fp32; bf16 autocast saves less) per token x the batch's tokens
  per segment, the batch itself, and the measured resident memory of a process with torch
  imported.

The stages run in the demo's order; the trainings, evaluations and diagnostics share ``jobs``
processes on the CPU's cores (one GPU: one after the other), so the total is data + VAE +
encoding + max(longest run, their CPU-seconds / parallel processes) + report.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

from l2world.errors import L2WorldError

BENCH_JSON = "docs/bench/plan.json"
_REPO = Path(__file__).resolve().parents[2]


class DiskError(L2WorldError, OSError):
    """A stage's output would not fit the free disk."""


@dataclass(frozen=True)
class Figure:
    value: float
    unit: str
    source: str


# docs/bench/plan.json (benchmark/plan_throughputs.py), copied here for installs without the
# docs; tests/test_plan_resources.py checks the copy against the file. Measured under load
# (load average 6-12 on 2 cores): only FLOP counts and ratios within one run are used.
PLAN_BENCH = {
    "generate.first-person-32.frames_per_s": 2094.2,
    "generate.first-person-128.frames_per_s": 288.6,
    "train.flops_per_step": 37333897216,
    "rss_after_import_mib": 284.0,
}


def _bench(key: str, unit: str) -> Figure:
    path = _REPO / BENCH_JSON
    value = PLAN_BENCH[key]
    if path.is_file():
        d = json.loads(path.read_text())
        for k in key.split("."):
            d = d[k]
        value = float(d)
    return Figure(value, unit, f"{BENCH_JSON}: {key}")


def figures() -> dict[str, Figure]:
    """Every measured or assumed figure the plan is scaled from, with its source."""
    fp32, fp128 = (_bench(f"generate.first-person-{r}.frames_per_s", "") for r in (32, 128))
    return {
        "gen_raw": Figure(8204, "frames/s per worker (top-down raw, 15 x 15, window 5)",
                          "measured: generation_seconds 31.205 of 256,000 frames, 1 worker, "
                          "in /work/exp/data/many/manifest.json (l2world demo maze --plan cpu "
                          "data, this 2-core CPU, 2026-12-17)"),
        "gen_fp32": Figure(16_560 / 2, "frames/s per worker (first-person, 32 px)",
                           "docs/benchmarks.md, Mazes: cpu-few-l compiled, quiet machine, "
                           "2 workers, 250K frames: 16,560 frames/s"),
        "gen_fp128_ratio": Figure(fp32.value / fp128.value, "x the 32 px time per frame",
                                  f"{BENCH_JSON}: generate.first-person-32 / -128.frames_per_s "
                                  f"({fp32.value:g} / {fp128.value:g}, one run)"),
        # CPU-seconds per step as the demo runs it: its trainings side by side, three
        # processes on the two cores (one process alone: 1.51 s, benchmark/gsa_train_step.py)
        "train_ref_s": Figure(1.79, "CPU-s/step (l2world-raw maze-raw-cpu, 16 x 1000, 1 "
                              "thread, 3 processes on 2 cores)",
                              "measured: train many of l2world demo maze --plan cpu, 400 steps "
                              "in 1,184 s at 2/3 of a core: 1.97 CPU-s/step, over its 1.10x the "
                              "FLOPs of this step (recall head), quiet 2-core CPU, 2026-12-22 "
                              "(docs/results.md)"),
        # evaluation of a top-down-raw set on the CPU: the model, the restarts, the ideal and
        # recall learners and the recall tags (the learners are not FLOPs of the model)
        "eval_raw": Figure(2_980, "evaluated frames per CPU-s (top-down raw, restarts "
                           "included)", "measured: evaluate many on unseen of l2world demo maze "
                           "--plan cpu, 175,840 frames in 88 s at 2/3 of a core, quiet 2-core "
                           "CPU, 2026-12-22 (docs/results.md)"),
        "train_ref_flops": _bench("train.flops_per_step", "FLOP/step (the same step, counted "
                                  "by FlopCounterMode)"),
        "base_rss": _bench("rss_after_import_mib", "MiB (a process with torch and l2world)"),
        "vae_train": Figure(111, "img/s (cpu32 train step, fp32, 1 thread)",
                            "docs/benchmarks.md, VAE (stage 1) table"),
        "vae_encode": Figure(660, "img/s (cpu32 encode, channels_last, 1 thread)",
                             "docs/benchmarks.md, VAE (stage 1) table"),
        "gpu_flops": Figure(989e12 * 0.25, "FLOP/s",
                            "assumed: 25 % of the H100 SXM's dense bf16 peak, 989 TFLOP/s "
                            "(NVIDIA datasheet); not measured, no GPU has run here"),
        "results_frame": Figure(28, "B per evaluated frame",
                                "measured: evaluate parquet of 16 x 1000 frames, 451,041 B "
                                "(/work/exp/results/ladder-lookup-s400__eval-unseen-*)"),
        "results_file": Figure(20_000, "B per results file",
                               "measured: evaluate parquet of 4 x 40 frames, 24,286 B "
                               "(l2world demo maze --plan tiny, this 2-core CPU)"),
        "report_bytes": Figure(1_843_991, "B", "measured: du -sb report/ of l2world demo maze "
                               "--plan tiny, this 2-core CPU"),
        "report_s": Figure(6, "s", "measured: docs/results.md, 'l2world demo maze', report 6 s"),
        "frame_store_ratio": Figure(4.15, "x (raw / zstd-3 frames, 128 px)",
                                    "measured: 100K first-person frames at 128 px, 4.92 GB raw, "
                                    "1.18 GB as --frame-store zstd (docs/maze-datasets.md, "
                                    "Frame store)"),
    }


# --- bytes on disk -------------------------------------------------------------------------
NPY_HEADER = 128
CHECKSUMS_PER_FILE = 160  # checksums.json bytes per shard file (1,424 B for 9 files)
MANIFEST_BASE, MANIFEST_PER_SHARD = 3000, 1600
TASK_BASE, TASK_PER_CELL = 1233, 17.5  # tasks.json bytes per env: base + per grid cell
DATASET_JSON = 260
TRAJ_BYTES = {"noise": 4, "env_index": 4, "task_id": 64}  # per trajectory
STEP_BYTES = {"first-person": {"action": 1, "reward": 4, "pose": 24, "target": 2, "collided": 1},
              "topdown": {"action": 1, "reward": 4, "pose": 6, "target": 2, "collided": 1}}


def obs_bytes(view: str, resolution: int, window: int) -> int:
    return window * window * 3 * 4 if view == "topdown-raw" else resolution * resolution * 3


def set_layout(name: str) -> dict:
    """Trajectories, length, frames and shards of maze set ``name`` at scale 1."""
    from l2world.data.maze import SHARD_FRAMES
    from l2world.data.maze_sets import get_spec
    spec = get_spec(name)
    per_env, traj_len = spec.sizes(1.0)
    n_traj = per_env * spec.n_envs
    shard_traj = max(1, SHARD_FRAMES // traj_len)
    return {"n_envs": spec.n_envs, "maze_size": spec.maze_size, "n_traj": n_traj,
            "traj_len": traj_len, "frames": n_traj * traj_len, "shard_traj": shard_traj,
            "shards": math.ceil(n_traj / shard_traj)}


def store_bytes(lay: dict, step_obs: int, view: str, obs_files: int = 1) -> int:
    """Bytes of a sharded store: ``step_obs`` observation bytes per step in ``obs_files``
    arrays, the view's other per-step arrays and the per-trajectory ones."""
    steps = STEP_BYTES["topdown" if view.startswith("topdown") else "first-person"]
    files = obs_files + len(steps) + len(TRAJ_BYTES)
    per_shard = files * (NPY_HEADER + CHECKSUMS_PER_FILE) + MANIFEST_PER_SHARD
    tasks = lay["n_envs"] * (TASK_BASE + TASK_PER_CELL * lay["maze_size"] ** 2)
    return int(lay["frames"] * (step_obs + sum(steps.values()))
               + lay["n_traj"] * sum(TRAJ_BYTES.values()) + lay["shards"] * per_shard
               + MANIFEST_BASE + DATASET_JSON + tasks)


# --- the model: parameters, FLOPs and activations per token --------------------------------
def _latent_spec(z: int, n_actions: int, vae_cfg: dict):
    from l2world.data.spec import DataSpec
    return DataSpec("latent", "latent_mean", (z,), "float32", n_actions,
                    extra={"std_key": "latent_std",
                           "vae": {"path": "", "sha256": "", "config": vae_cfg}})


def _build(cfg, spec, device: str = "cpu"):
    import torch

    from l2world.runs import build_model
    with torch.device(device):
        return build_model(cfg, spec)


def model_profile(cfg, spec, tokens: int, timing: bool = True) -> dict:
    """Parameters (all, counted on the meta device) and, with ``timing``, FLOPs and saved
    activation bytes per token of one forward + backward of ``tokens`` steps at batch 1 (models
    over 5M parameters with ``n_layers``: at 1 and 2 layers, extrapolated to L)."""
    from dataclasses import replace
    params = sum(p.numel() for p in _build(cfg, spec, "meta").parameters())
    out = {"params": params}
    if not timing:
        return out
    layers = getattr(cfg.model, "n_layers", None)
    if layers and params > 5_000_000:
        a, b = (_measure(replace(cfg, model=replace(cfg.model, n_layers=n)), spec, tokens)
                for n in (1, 2))
        out.update({k: a[k] + (layers - 1) * (b[k] - a[k]) for k in a})
        out["extrapolated_from_layers"] = [1, 2]
    else:
        out.update(_measure(cfg, spec, tokens))
    return out


def _measure(cfg, spec, tokens: int) -> dict:
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from l2world.bench.world_models import _batch
    torch.manual_seed(0)
    model = _build(cfg, spec)
    weights = {p.data_ptr() for p in model.parameters()}
    seen, saved = set(), [0]

    def pack(t):
        ptr = t.untyped_storage().data_ptr() if t.device.type != "meta" else id(t)
        if ptr not in weights and ptr not in seen:
            seen.add(ptr)
            saved[0] += t.untyped_storage().nbytes()
        return t

    b = _batch(spec, 1, tokens + 1)
    with FlopCounterMode(display=False) as fc:
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            loss, _, _ = model.loss(b, None)
        loss.backward()
    return {"flops_per_token": fc.get_total_flops() / tokens,
            "act_bytes_per_token": saved[0] / tokens}


def _vae_profile(vae_cfg, timing: bool) -> dict:
    import torch

    from l2world.models.vae import VAE, vae_loss
    with torch.device("meta"):
        params = sum(p.numel() for p in VAE(vae_cfg).parameters())
    out = {"params": params}
    if not timing:
        return out
    from torch.utils.flop_counter import FlopCounterMode
    torch.manual_seed(0)
    vae = VAE(vae_cfg)
    x = torch.rand(1, 3, vae_cfg.resolution, vae_cfg.resolution)
    with FlopCounterMode(display=False) as fc:
        vae_loss(vae, x, 0.0)[0].backward()
    train = fc.get_total_flops()
    with FlopCounterMode(display=False) as fc, torch.no_grad():
        vae.encode(x)
    out.update({"train_flops_per_img": train, "encode_flops_per_img": fc.get_total_flops()})
    return out


# --- the stages ------------------------------------------------------------------------------
@dataclass
class Stage:
    name: str
    kind: str  # generate | vae | encode | train | evaluate | diagnose | report
    path: str  # output, relative to the demo's out dir
    device: str  # cpu | cuda
    frames: int = 0
    disk_raw: int = 0
    disk_stored: int = 0
    ram: int = 0
    gpu_mem: int | None = None
    seconds: float = 0.0
    sources: list[str] = field(default_factory=list)


def _n_params_bytes(n: int) -> int:
    return 16 * n  # fp32 weights, gradients, AdamW's two moments


def plan_stages(plan: str = "cpu", scale: float = 1.0, overrides=(), seed: int = 0,
                workers: int = 2, threads: int = 1, with_baselines: bool = False,
                timing: bool = True) -> tuple[list[Stage], dict]:
    """The stages of ``l2world demo maze`` with these arguments, and the run facts (plan,
    device, cores, jobs, figures used). ``timing=False``: disk only (no model is run)."""
    from l2world import demo_maze as dm
    from l2world.models.vae import VAEConfig
    from l2world.train.trainer import total_steps
    from l2world.train.vae import total_steps as vae_total_steps
    if plan not in dm.PLANS:
        raise dm.DemoError(f"unknown maze demo plan {plan!r}; valid: {', '.join(dm.PLANS)}")
    p = dm._scaled(dm.PLANS[plan], scale)
    fig = figures()
    names, evals = dm.set_names(p)
    device = next((kv.split("=", 1)[1] for kv in overrides if kv.startswith("device=")),
                  "cuda" if plan == "paper" else "cpu")
    gpu = device.startswith("cuda")
    cores = os.cpu_count() or 1
    gen_par = max(1, min(workers, cores))
    base = fig["base_rss"].value * 2 ** 20
    stages: list[Stage] = []

    # 1. data
    ob = obs_bytes(p.view, p.resolution, p.window)
    if p.view == "topdown-raw" or p.view == "topdown":
        per_frame, gen_src = 1 / fig["gen_raw"].value, "gen_raw"
    else:  # first-person: per-frame time linear in pixels through the 32 and 128 px figures
        t32 = 1 / fig["gen_fp32"].value
        t128 = t32 * fig["gen_fp128_ratio"].value
        per_frame = t32 + (t128 - t32) * (p.resolution ** 2 - 32 ** 2) / (128 ** 2 - 32 ** 2)
        gen_src = "gen_fp32, gen_fp128_ratio"
    layouts = {}
    for k, n in {**names, **evals}.items():
        lay = layouts[k] = set_layout(n)
        b = store_bytes(lay, ob, p.view)
        stored = b if p.frame_store == "raw" or p.view != "first-person" else store_bytes(
            lay, ob / fig["frame_store_ratio"].value, p.view)
        shard = lay["shard_traj"] * lay["traj_len"] * (ob + 14)
        stages.append(Stage(f"generate {k}", "generate", f"data/{k}", "cpu", lay["frames"], b,
                            stored, int(base + gen_par * (base + 2.5 * shard)),
                            seconds=lay["frames"] * per_frame / gen_par,
                            sources=[gen_src, "base_rss"] + (["frame_store_ratio"] if stored != b
                                                             else [])))

    # 2. VAE and latents (frame plans)
    if p.view == "topdown-raw":
        from l2world.data.maze_topdown import topdown_spec
        spec = topdown_spec(p.view, p.window, p.window)
    else:
        from l2world.data.maze_topdown import N_ACTIONS
        from l2world.train.vae_config import PRESETS as VAE_PRESETS
        from l2world.train.vae_config import VAETrainConfig
        from l2world.config import build
        vae_set = [f"threads={threads}"] + ([f"max_steps={p.vae_steps}"] if p.vae_steps else [])
        vcfg = build(VAETrainConfig, VAE_PRESETS, [p.vae_preset], vae_set)
        mcfg = vcfg.model_config()
        vp = _vae_profile(mcfg, timing)
        ref = _vae_profile(VAEConfig(**{k: v for k, v in VAE_PRESETS["cpu32"].items()
                                        if k in VAEConfig.__dataclass_fields__}), timing)
        frames = layouts["many"]["frames"]
        steps = vae_total_steps(vcfg, frames)
        st = Stage("train VAE", "vae", "vae", device, steps * vcfg.batch_size,
                   12 * vp["params"], 12 * vp["params"], sources=["vae_train", "base_rss"])
        img = vcfg.batch_size * 3 * mcfg.resolution ** 2 * 4
        if timing:
            eff = _eff(gpu, fig, ref["train_flops_per_img"] * fig["vae_train"].value)
            st.seconds = steps * vcfg.batch_size * vp["train_flops_per_img"] / eff
        _memory(st, gpu, base, _n_params_bytes(vp["params"]) + 8 * img, 2 * img)
        stages.append(st)
        n_act = N_ACTIONS if p.view == "topdown" else 17
        spec = _latent_spec(mcfg.latent_dim, n_act, mcfg.to_dict())
        for k in names:
            lay = layouts[k]
            b = store_bytes(lay, 8 * mcfg.latent_dim, p.view, obs_files=2)
            st = Stage(f"encode {k}", "encode", f"latents/{k}", device, lay["frames"], b, b,
                       sources=["vae_encode", "base_rss"])
            if timing:
                eff = _eff(gpu, fig, ref["encode_flops_per_img"] * fig["vae_encode"].value)
                st.seconds = lay["frames"] * vp["encode_flops_per_img"] / eff
            shard = lay["shard_traj"] * lay["traj_len"] * (ob + 8 * mcfg.latent_dim)
            _memory(st, gpu, base, 4 * vp["params"] + 256 * 3 * mcfg.resolution ** 2 * 16, shard)
            stages.append(st)

    # 3. training
    kw = dict(seed=seed, threads=threads, overrides=overrides)
    plan_runs = dm.demo_runs(p, with_baselines)
    runs = {k: dm.run_config(p, model, **kw, **run_kw)
            for k, (model, _, run_kw) in plan_runs.items()}
    data_of = {k: role for k, (_, role, _) in plan_runs.items()}
    profiles = {}
    eff_train = _eff(gpu, fig, fig["train_ref_flops"].value / fig["train_ref_s"].value) \
        if timing else 1.0
    for k, cfg in runs.items():
        lay = layouts[data_of[k]]
        seg = min(cfg.data.segment_len or lay["traj_len"], lay["traj_len"])
        key = (cfg.model_name, json.dumps(asdict(cfg.model), sort_keys=True, default=str))
        if key not in profiles:
            profiles[key] = model_profile(cfg, spec, min(seg, 1000, lay["traj_len"] - 1), timing)
        prof = profiles[k] = profiles[key]
        steps = total_steps(cfg.optim, lay["n_traj"])
        tokens = cfg.optim.batch_size * lay["traj_len"]
        ckpt = 12 * prof["params"]
        st = Stage(f"train {k}", "train", f"runs/{k}", device, steps * tokens, ckpt, ckpt,
                   sources=["train_ref_s", "train_ref_flops", "base_rss"]
                   + (["gpu_flops"] if gpu else []))
        batch_bytes = tokens * (spec.obs_shape[0] * 4 if spec.obs_kind != "image" else ob) * 2
        if timing:
            st.seconds = steps * tokens * prof["flops_per_token"] / eff_train
            act = prof["act_bytes_per_token"] * cfg.optim.batch_size * seg
            _memory(st, gpu, base, _n_params_bytes(prof["params"]) + act + batch_bytes,
                    3 * batch_bytes)
        stages.append(st)

    # 4. evaluation and diagnostics
    from l2world.eval.evaluate import EvalConfig, restart_positions
    scored = {k: dm.scored_sets(k) for k in runs}
    stride = EvalConfig.restart_stride
    for k in runs:
        prof = profiles[k]
        for e in scored[k]:
            lay = layouts[e]
            T = lay["traj_len"]
            restarted = sum(len(restart_positions(T, w, p.restart_from, stride)) * w
                            for w in p.restarts)
            frames = lay["n_traj"] * (T + restarted)
            b = int(fig["results_file"].value + fig["results_frame"].value * lay["frames"])
            st = Stage(f"evaluate {k} on {e}", "evaluate", "results", device, frames, b, b,
                       sources=["train_ref_s", "train_ref_flops", "results_frame",
                                "results_file", "base_rss"])
            if timing and not gpu and p.view == "topdown-raw":
                st.sources = ["eval_raw", "results_frame", "results_file", "base_rss"]
                st.seconds = frames / fig["eval_raw"].value
            elif timing:
                st.seconds = frames * prof["flops_per_token"] / 3 / eff_train
            if timing:
                L = max(1, getattr(runs[k].model, "n_layers", 1))
                act = 2 * prof["act_bytes_per_token"] / L * p.eval_batch * T
                _memory(st, gpu, base, 4 * prof["params"] + act,
                        p.eval_batch * T * spec.obs_shape[-1] * 4 * 3)
            stages.append(st)
    from l2world.eval.diagnose.shuffle import ShuffleConfig
    shuffle = ShuffleConfig(contexts=p.shuffle_contexts, seed=seed)
    diag = []
    for k, sets in dm.SHUFFLES.items():
        for e in sets:
            lay = layouts[e]
            ctx = [c for c in shuffle.contexts if c < lay["traj_len"]]
            diag.append((f"shuffle {k} on {e}", k, lay["n_traj"] * shuffle.positions
                         * (1 + len(shuffle.fractions)) * sum(ctx)))
        diag.append((f"memory map of {k}", k, layouts["homogeneous"]["frames"]))
    diag.append(("prediction strips", "many",
                 len(names) * min(p.strips.search, layouts["unseen"]["n_traj"])
                 * layouts["unseen"]["traj_len"]))
    for label, k, frames in diag:
        st = Stage(label, "diagnose", "results", device, frames, 50_000, 50_000,
                   sources=["train_ref_s", "train_ref_flops", "base_rss"])
        if timing:
            st.seconds = frames * profiles[k]["flops_per_token"] / 3 / eff_train
            _memory(st, gpu, base, 4 * profiles[k]["params"], 0)
        stages.append(st)

    # 5. report
    rb = int(fig["report_bytes"].value)
    stages.append(Stage("report", "report", "report", "cpu", 0, rb, rb, int(base),
                        seconds=fig["report_s"].value, sources=["report_bytes", "report_s"]))
    used = sorted({s for st in stages for s in ", ".join(st.sources).split(", ")})
    facts = {"plan": plan, "scale": scale, "device": device, "cores": cores,
             "workers": workers, "jobs": p.jobs if workers > 1 else 1,
             "figures": {k: asdict(fig[k]) for k in used},
             "models": {k: profiles[k] for k in runs}, "as_stored": "raw (the demo writes raw "
             ".npy shards: as stored = raw)"}
    facts["total_s"] = total_seconds(stages, facts)
    return stages, facts


def _eff(gpu: bool, fig: dict, cpu_flops: float) -> float:
    """Effective FLOP/s of one process: the CPU figure measured for this kind of work, or the
    assumed GPU figure."""
    return fig["gpu_flops"].value if gpu else cpu_flops


def _memory(st: Stage, gpu: bool, base: float, device_bytes: float, host_bytes: float) -> None:
    if gpu:
        st.gpu_mem, st.ram = int(device_bytes), int(base + host_bytes)
    else:
        st.ram = int(base + device_bytes + host_bytes)


def total_seconds(stages: list[Stage], facts: dict) -> float:
    """Wall time: data, VAE, encoding in turn; trainings, evaluations and diagnostics side by
    side (``jobs`` processes on the cores; one GPU runs them in turn), then the report."""
    serial = sum(s.seconds for s in stages if s.kind in ("generate", "vae", "encode", "report"))
    pooled = [s for s in stages if s.kind in ("train", "evaluate", "diagnose")]
    par = 1 if facts["device"].startswith("cuda") else max(1, min(facts["jobs"],
                                                                  facts["cores"]))
    longest = max((s.seconds for s in pooled if s.kind == "train"), default=0.0)
    slow = max(1.0, facts["jobs"] / facts["cores"]) if par > 1 else 1.0  # jobs share cores
    return serial + max(longest * slow, sum(s.seconds for s in pooled) / par)


# --- the disk check --------------------------------------------------------------------------
def _tree_bytes(path: Path) -> int:
    if not path.exists():
        return 0
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def check_disk(stages: list[Stage], out: str | Path) -> None:
    """Raise DiskError (one line) for the first stage whose output, added to those before it
    (less what is already on disk: a resumed demo), would not fit the free disk of ``out``."""
    out = Path(out)
    probe = out
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    need, done = 0, {}
    for st in stages:
        if st.path not in done:
            done[st.path] = _tree_bytes(out / st.path)
        have = min(done[st.path], st.disk_stored)
        done[st.path] -= have
        need += st.disk_stored - have
        if need > free:
            raise DiskError(f"demo maze: stage '{st.name}' would bring the output to "
                            f"{fmt_bytes(need)} in {out}, {fmt_bytes(free)} free; refused "
                            "before any stage started")


# --- printing --------------------------------------------------------------------------------
def fmt_bytes(n: float | None) -> str:
    if n is None:
        return "-"
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000
    return ""


def fmt_seconds(s: float) -> str:
    for unit, k in (("d", 86400), ("h", 3600), ("min", 60)):
        if s >= k:
            return f"{s / k:.3g} {unit}"
    return f"{s:.3g} s"


def table(stages: list[Stage], facts: dict) -> str:
    rows = [("stage", "device", "frames", "disk raw", "disk stored", "peak RAM", "GPU mem",
             "time", "from")]
    for s in stages:
        rows.append((s.name, s.device, f"{s.frames:,}", fmt_bytes(s.disk_raw),
                     fmt_bytes(s.disk_stored), fmt_bytes(s.ram) if s.ram else "-",
                     fmt_bytes(s.gpu_mem), fmt_seconds(s.seconds), ", ".join(s.sources)))
    disk = sum(s.disk_stored for s in stages)
    rows.append(("total", facts["device"], f"{sum(s.frames for s in stages):,}",
                 fmt_bytes(sum(s.disk_raw for s in stages)), fmt_bytes(disk),
                 fmt_bytes(max(s.ram for s in stages)),
                 fmt_bytes(max((s.gpu_mem or 0 for s in stages), default=0) or None),
                 fmt_seconds(facts["total_s"]), "side-by-side rule"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [f"resource plan of `l2world demo maze --plan {facts['plan']}` (scale "
             f"{facts['scale']}, device {facts['device']}, {facts['cores']} cores, "
             f"{facts['workers']} workers, {facts['jobs']} jobs); as stored: "
             f"{facts['as_stored']}"]
    lines += ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) if i < 8 else c
                        for i, (c, w) in enumerate(zip(r, widths))).rstrip() for r in rows]
    lines.append("figures:")
    for k, f in facts["figures"].items():
        lines.append(f"  {k}: {f['value']:,.6g} {f['unit']} ({f['source']})")
    return "\n".join(lines)


def dry_run(out: str | Path = "demo-maze", plan: str = "cpu", scale: float = 1.0, overrides=(),
            seed: int = 0, workers: int = 2, threads: int = 1, with_baselines: bool = False,
            json_path: str | Path | None = None) -> list[Stage]:
    """Print the resource plan (and write it as JSON to ``json_path``); then the disk check of
    ``out`` (DiskError when a stage would not fit)."""
    stages, facts = plan_stages(plan, scale, overrides, seed, workers, threads, with_baselines)
    print(table(stages, facts), flush=True)
    if json_path is not None:
        doc = {**facts, "stages": [asdict(s) for s in stages]}
        Path(json_path).write_text(json.dumps(doc, indent=1) + "\n")
    check_disk(stages, out)
    return stages
