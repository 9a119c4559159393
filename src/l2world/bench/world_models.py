"""The world models side by side (part of ``l2world bench model``): trainable parameters,
training frames/s and inference ms/step of L2World and the baselines (``dreamer``, ``nwm``) at
the CPU presets, each built from the registry exactly as ``l2world train`` builds it.

Training: one batch of the preset's batch size on synthetic data of the preset's family
(cart-pole vectors, or VAE latents with the maze-cpu VAE's size Z = 128), forward + backward
through the trainer's own ``accumulate`` (block recurrence over the preset's segments), no
optimizer step; frames/s = B x T / seconds. Inference: ms per ``step`` at batch 1 on latents
(the VAE's encoder and decoder, the same for every latent model, are not timed). Models
alternate within each repeat; medians are reported.
"""

from __future__ import annotations

import statistics
import time

import torch

from l2world.config import ConfigError
from l2world.data.spec import DataSpec, cartpole_spec
from l2world.models.base import baseline_names
from l2world.models.vae import VAEConfig
from l2world.run_config import build_run_config
from l2world.runs import build_model
from l2world.train.trainer import accumulate

# (presets, spec, L2World model, T of a training window): the CPU presets of both families
FAMILIES = {
    "cpu": (("cartpole", "cpu"), "raw", "l2world-raw", 200),
    "maze-cpu": (("maze-cpu",), "latent", "l2world-image", 1000),  # cpu-many-l trajectories
    "tiny": (("cartpole", "tiny"), "raw", "l2world-raw", 20),  # tests
    # the maze demo's CPU rung (5 x 5 top-down window as raw cells, 1000-step trajectories),
    # L2World with each recall lever of issue 18 (docs/model.md, "Recall levers")
    "maze-raw-cpu": (("maze-raw-cpu",), "topdown-raw", "l2world-raw", 1000),
}
# (row label, registered model, config overrides) per family; the default is L2World and the
# baselines at the family's presets
LEVER_ROWS = (("l2world-raw", "l2world-raw", {}),
              ("+short_conv", "l2world-raw", {"short_conv": 4}),
              ("+short_conv +half-lives", "l2world-raw",
               {"short_conv": 4, "gate_half_life_min": 10, "gate_half_life_max": 1000}),
              ("hybrid ag +short_conv", "l2world-raw", {"mixers": "ag", "short_conv": 4}),
              ("transformer +short_conv", "transformer", {"short_conv": 4}),
              ("hybrid ag +lookup_init", "l2world-raw",
               {"mixers": "ag", "short_conv": 4, "rope": False, "lookup_init": True}),
              ("+recall_head", "l2world-raw", {"recall_head": True}),
              ("+n_heads=8 (heads of 16)", "l2world-raw", {"n_heads": 8}),
              ("+d_model=256 (heads of 64)", "l2world-raw", {"d_model": 256}),
              ("+n_slots=256 (more state)", "l2world-raw", {"n_slots": 256}))
ROWS = {"maze-raw-cpu": LEVER_ROWS}
# the maze-cpu pipeline's VAE (train-vae --preset cpu32: Z = 128; docs/results.md)
MAZE_VAE = VAEConfig(resolution=32, latent_dim=128, channels=(16, 32, 64), blocks_per_stage=1,
                     latent_channels=16)


def family_spec(kind: str) -> DataSpec:
    if kind == "raw":
        return cartpole_spec()
    if kind == "topdown-raw":
        from l2world.data.maze_topdown import topdown_spec
        return topdown_spec("topdown-raw", 5, 5)
    return DataSpec("latent", "latent_mean", (MAZE_VAE.latent_dim,), "float32", 17,
                    extra={"std_key": "latent_std",
                           "vae": {"path": "", "sha256": "", "config": MAZE_VAE.to_dict()}})


def parameter_count(model) -> int:
    """Trainable parameters (a frozen VAE is not counted)."""
    return sum(p.numel() for p in model.trainable_parameters())


def _batch(spec: DataSpec, B: int, T: int) -> dict:
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(B, T, *spec.obs_shape, generator=g) * 0.3
    out = {spec.obs_key: obs, spec.action_key: torch.randint(0, spec.n_actions, (B, T), generator=g)}
    if spec.obs_kind == "latent":
        out["latent_std"] = torch.full_like(obs, 0.1)
    for key in (spec.reset_key, spec.terminated_key):
        if key:
            out[key] = torch.zeros(B, T, dtype=torch.bool)
    return out


def _seconds(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _runners(name: str, presets, kind: str, T: int, decode_steps: int, overrides=(),
             label: str | None = None):
    cfg = build_run_config(name, presets, dict(overrides))
    spec = family_spec(kind)
    torch.manual_seed(0)
    model = build_model(cfg, spec)
    batch = _batch(spec, cfg.optim.batch_size, T)
    steps = [{k: v[:1, t] for k, v in batch.items()} for t in range(decode_steps)]
    segment = cfg.data.segment_len or T

    def train():
        model.train()
        model.zero_grad(set_to_none=True)
        accumulate(model, batch, segment)

    @torch.no_grad()
    def infer():
        model.eval()
        state = None
        for x in steps:
            _, state = model.step(x, state)

    info = {"model": label or name, "registered_model": name, "params": parameter_count(model), "batch_size": cfg.optim.batch_size,
            "T": T, "segment_len": segment, "config": cfg.to_dict()["model"]}
    return info, train, infer


def bench_world_models(families=tuple(FAMILIES), repeats: int = 3, decode_steps: int = 16,
                       threads: int = 1) -> list[dict]:
    """Rows (family, model, params, params_ratio to L2World, train_frames_per_s,
    infer_ms_per_step, medians and samples)."""
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise ConfigError(f"bench model: world-model presets {unknown}; valid: "
                          f"{', '.join(FAMILIES)}")
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    rows = []
    try:
        for fam in families:
            presets, kind, ours, T = FAMILIES[fam]
            rows_of = ROWS.get(fam, [(n, n, {}) for n in (ours, *baseline_names())])
            runs = [_runners(n, presets, kind, T, decode_steps, o, label)
                    for label, n, o in rows_of]
            for _, train, infer in runs:  # warm-up
                train()
                infer()
            tr, inf = [[] for _ in runs], [[] for _ in runs]
            for r in range(repeats):
                order = list(range(len(runs)))
                for i in order[r % len(runs):] + order[:r % len(runs)]:
                    tr[i].append(_seconds(runs[i][1]))
                    inf[i].append(1e3 * _seconds(runs[i][2]) / decode_steps)
            base = runs[0][0]["params"]
            for (info, _, _), t, ms in zip(runs, tr, inf):
                rows.append({"family": fam, "presets": list(presets), **info,
                             "params_ratio": info["params"] / base, "threads": threads,
                             "train_frames_per_s": info["batch_size"] * T / statistics.median(t),
                             "train_seconds_all": t, "infer_ms_per_step": statistics.median(ms),
                             "infer_ms_all": ms})
    finally:
        torch.set_num_threads(previous)
    return rows


def markdown_table(rows: list[dict]) -> str:
    lines = ["| presets | model | parameters | x L2World | train frames/s | inference ms/step |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| `{' '.join(r['presets'])}` | {r['model']} | {r['params']:,} | "
                     f"{r['params_ratio']:.2f} | {r['train_frames_per_s']:,.0f} | "
                     f"{r['infer_ms_per_step']:.2f} |")
    return "\n".join(lines)
