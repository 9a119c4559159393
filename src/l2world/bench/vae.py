"""``l2world bench vae``: VAE encode, decode and training-step images/s for the CPU presets, in
fp32, channels_last, bf16 autocast and both, measured side by side in one process (rounds
alternate between the variants; medians reported)."""

from __future__ import annotations

import statistics
import time

VARIANTS = {"fp32": (False, False), "channels_last": (True, False), "bf16": (False, True),
            "bf16+channels_last": (True, True)}


def _timer(fn, reps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def bench_vae(presets=("cpu32", "cpu64"), batch: int = 32, rounds: int = 3, reps: int = 1,
              variants=tuple(VARIANTS)) -> dict:
    import torch

    from l2world.config import build
    from l2world.models.vae import VAE, n_params, vae_loss
    from l2world.train.vae_config import PRESETS, VAETrainConfig
    out = {"batch": batch, "rounds": rounds, "reps": reps, "presets": {}}
    for name in presets:
        cfg = build(VAETrainConfig, PRESETS, [name]).model_config()
        torch.manual_seed(0)
        base = VAE(cfg)
        x = torch.rand(batch, 3, cfg.resolution, cfg.resolution)
        z = torch.randn(batch, cfg.latent_dim)
        jobs, times = {}, {v: {"encode": [], "decode": [], "train": []} for v in variants}
        for v in variants:
            cl, bf16 = VARIANTS[v]
            vae = VAE(cfg)
            vae.load_state_dict(base.state_dict())
            xi = x.contiguous(memory_format=torch.channels_last) if cl else x
            if cl:
                vae = vae.to(memory_format=torch.channels_last)
            opt = torch.optim.AdamW(vae.parameters(), lr=1e-4)

            def enc(vae=vae, xi=xi, bf16=bf16):
                with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                    vae.encode(xi)

            def dec(vae=vae, bf16=bf16):
                with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                    vae.decode(z)

            def step(vae=vae, xi=xi, bf16=bf16, opt=opt):
                with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                    loss, _ = vae_loss(vae, xi, 1e-7)
                loss.backward()
                opt.step()
                opt.zero_grad(set_to_none=True)

            jobs[v] = {"encode": enc, "decode": dec, "train": step}
            for fn in jobs[v].values():  # warm-up (oneDNN primitive creation)
                fn()
        for _ in range(rounds):
            for v in variants:
                for what, fn in jobs[v].items():
                    times[v][what].append(_timer(fn, reps))
        res = {"resolution": cfg.resolution, "latent_dim": cfg.latent_dim,
               "n_params": n_params(base)}
        for v in variants:
            res[v] = {f"{what}_images_per_s": round(batch / statistics.median(ts), 1)
                      for what, ts in times[v].items()}
        for v in variants[1:]:
            res[v]["vs_fp32"] = {what: round(res[v][f"{what}_images_per_s"] /
                                             res[variants[0]][f"{what}_images_per_s"], 3)
                                 for what in ("encode", "decode", "train")}
        out["presets"][name] = res
    return out
