"""``l2world bench``: speed measurements written as JSON (numbers quoted in docs/benchmarks.md)."""

from __future__ import annotations

import os
import platform
import shutil
import tempfile
import time
from pathlib import Path


def machine() -> dict:
    import torch
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((l.split(":", 1)[1].strip() for l in f if l.startswith("model name")), "")
    except OSError:
        pass
    return {"cpu": cpu or platform.processor(), "cores": os.cpu_count(),
            "python": platform.python_version(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(), "cuda": torch.version.cuda,
            "gpu": torch.cuda.get_device_name() if torch.cuda.is_available() else None}


def _timed_generate(generate, name: str, scale: float, workers: int) -> tuple[float, dict, int]:
    """(seconds, manifest config, bytes on disk) of generating ``name`` into a temporary dir."""
    import json
    tmp = Path(tempfile.mkdtemp(prefix="l2world-bench-"))
    try:
        t0 = time.perf_counter()
        root = generate(name, tmp / name, scale, 0, workers, progress=False)
        seconds = time.perf_counter() - t0
        config = json.loads((root / "manifest.json").read_text())["config"]
        size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return seconds, config, size


def bench_generate(name: str = "8k-envs-scope12", scale: float = 1.0, workers: int = 2) -> dict:
    from l2world.data.generate import generate_cartpole
    seconds, config, size = _timed_generate(generate_cartpole, name, scale, workers)
    steps = config["n_steps"]
    return {"dataset": name, "scale": scale, "workers": workers, "steps": steps,
            "seconds": round(seconds, 2), "steps_per_s": round(steps / seconds), "bytes": size}


def bench_maze_generate(name: str = "cpu-few-l", scale: float = 1.0, workers: int = 2) -> dict:
    """End-to-end maze data generation (oracle, dynamics, rendering, writing, checksums), the
    whole command from its first line: at scale 1, 100K frames at 32x32, so that the ~2 s each
    worker spends starting (imports, loading numba's cached kernels, the texture bank) weighs
    as it does on a real set (docs/maze-datasets.md#throughput)."""
    from l2world.data.maze import generate_maze
    load = os.getloadavg()[0]  # the machine is shared: the 1-minute load before and after
    seconds, config, size = _timed_generate(generate_maze, name, scale, workers)
    return {"dataset": name, "scale": scale, "workers": workers, "frames": config["n_frames"],
            "resolution": config["resolution"], "texture_filter": config["texture_filter"],
            "seconds": round(seconds, 2), "frames_per_s": round(config["n_frames"] / seconds),
            "bytes": size, "load_average": [load, os.getloadavg()[0]]}


def bench_train(presets=("cartpole",), steps: int = 20, compile_modes=(False, True)) -> dict:
    """Training-step throughput (tokens/s, forward + backward + AdamW) on random trajectories
    shaped like cart-pole data, eager vs torch.compile, measured in the same run."""
    import torch

    from l2world.data.spec import cartpole_spec
    from l2world.run_config import build_run_config
    from l2world.runs import build_model
    from l2world.train.trainer import accumulate
    cfg = build_run_config("l2world-raw", presets)
    B, T = cfg.optim.batch_size, 200
    g = torch.Generator().manual_seed(0)
    batch = {"obs": torch.randn(B, T, 4, generator=g) * 0.1,
             "action": torch.randint(0, 2, (B, T), generator=g),
             "reset": torch.zeros(B, T, dtype=torch.bool),
             "terminated": torch.zeros(B, T, dtype=torch.bool)}
    out = {"presets": list(presets), "batch_size": B, "seq_len": T, "steps": steps}
    for comp in compile_modes:
        torch.manual_seed(0)
        model = build_model(cfg, cartpole_spec())
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
        if comp:
            model.compile()

        def one_step():
            accumulate(model, batch, T)
            opt.step()
            opt.zero_grad(set_to_none=True)

        t0 = time.perf_counter()
        one_step()
        one_step()
        warm = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(steps):
            one_step()
        dt = time.perf_counter() - t0
        out["compile" if comp else "eager"] = {
            "tokens_per_s": round(B * (T - 1) * steps / dt), "s_per_step": round(dt / steps, 4),
            "warmup_s": round(warm, 2)}
    return out


def run_bench(what: str, args) -> dict:
    result = {"bench": what, "machine": machine(), "time": time.strftime("%Y-%m-%d %H:%M:%S")}
    if what == "generate":
        result.update(bench_generate(scale=args.scale, workers=args.workers))
    elif what == "train":
        modes = (False,) if args.no_compile else (False, True)
        result.update(bench_train([p for i in args.preset for p in i.split(",")], args.steps,
                                  modes))
    elif what == "maze-generate":
        result.update(bench_maze_generate(scale=args.scale, workers=args.workers))
    elif what == "maze":
        from l2world.bench.maze_render import bench_maze_render
        result.update(bench_maze_render())
    elif what == "vae":
        from l2world.bench.vae import bench_vae
        result.update(bench_vae())
    elif what == "gsa":
        from l2world.bench.gsa import bench_gsa_from_args
        result.update(bench_gsa_from_args(args))
    elif what == "model":
        from l2world.bench.model import bench_model_from_args
        result.update(bench_model_from_args(args))
    elif what == "frame-store":
        from l2world.bench.frame_store import bench_frame_store
        if not args.dataset:
            from l2world.config import ConfigError
            raise ConfigError("bench frame-store: --dataset DIR (a first-person set) is required")
        result.update(bench_frame_store(args.dataset, names=args.variants))
    elif what == "stage2":
        from l2world.bench.stage2 import bench_stage2
        if not args.dataset:
            from l2world.config import ConfigError
            raise ConfigError("bench stage2: --dataset DIR (a latent store or raw set) is required")
        result.update(bench_stage2(args.dataset, [p for i in args.preset for p in i.split(",")]
                                   if args.preset != ["cartpole"] else ["maze-cpu"], args.steps,
                                   model=args.model, overrides=args.set))
    return result
