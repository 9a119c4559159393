"""Training config and presets (``l2world train --preset NAME [NAME ...]``; presets stack)."""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True)
class TrainConfig:
    # model (see models.world_model.WorldModelConfig)
    d_model: int = 128  # D
    n_layers: int = 4  # L
    n_heads: int = 4  # d
    n_slots: int = 64  # l_M
    chunk_size: int = 16  # GSA chunk length
    # optimisation
    batch_size: int = 128  # trajectories per step
    epochs: float = 100.0  # passes over the training set (used when max_steps == 0)
    max_steps: int = 0  # optimizer steps; 0 means derive from epochs
    lr: float = 1e-4  # peak learning rate (paper: 1e-4)
    lr_final: float = 2.04e-5  # learning rate at the end of the cosine decay (paper: 2.04e-5)
    warmup_steps: int = 1000  # linear warm-up from 0
    weight_decay: float = 0.01  # AdamW (PyTorch default)
    grad_clip: float = 1.0  # max global gradient norm
    seq_len: int = 0  # window length in steps; 0 means the whole trajectory
    segment_len: int = 0  # block recurrence: segment length with the state carried; 0 = off
    # run
    seed: int = 0
    device: str = "auto"  # "auto" (CUDA when available, else CPU), "cpu", "cuda", "cuda:N"
    threads: int = 0  # torch intra-op threads; 0 leaves torch's default
    compile: bool = False  # torch.compile the training step (measured: docs/benchmarks.md)
    log_every: int = 25  # steps between metric rows (JSONL, TensorBoard)
    ckpt_every: int = 200  # steps between checkpoints (also saved at the end and on SIGINT/TERM)
    keep_every: int = 0  # also keep a snapshot every N steps (early-stage checkpoints); 0 = off

    def model_config(self):
        from l2world.models.world_model import WorldModelConfig  # keeps torch out of `generate`
        names = {f.name for f in fields(WorldModelConfig)}
        return WorldModelConfig(**{k: getattr(self, k) for k in names if hasattr(self, k)})


PRESETS: dict[str, dict] = {
    # Paper scale (appendix: D=128, L=4, d=4, l_M=64; batch 128, 100 epochs, 1e-4 -> 2.04e-5).
    "cartpole": {},
    # This machine: a smaller model and a step budget that trains in a few minutes on 2 cores.
    "cpu": dict(d_model=64, n_layers=2, n_heads=4, n_slots=32, batch_size=32, max_steps=600,
                lr=2e-3, lr_final=1e-4, warmup_steps=100, log_every=25, ckpt_every=250),
    # Tests and smoke runs.
    "tiny": dict(d_model=16, n_layers=1, n_heads=2, n_slots=8, batch_size=4, max_steps=6,
                 warmup_steps=2, lr=1e-3, log_every=2, ckpt_every=3),
}
