"""``l2world bench stage2``: end-to-end training throughput of a world model on a real dataset
(data loading included), for each number of loader workers, side by side in one process.

It trains ``steps`` steps into a temporary run directory with the trainer itself and reads the
trainer's own log: frames (tokens) per second, and the data time (seconds the step waited for
its batch) against the step time. Goal of issue 8: data time under 10 % of step time.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from l2world.data.format import ShardedDataset
from l2world.data.spec import spec_of
from l2world.models.base import default_model_for
from l2world.run_config import build_run_config
from l2world.train.trainer import train


def bench_stage2(dataset: str, presets=("maze-cpu",), steps: int = 20, workers=(0, 2),
                 model: str | None = None, overrides=()) -> dict:
    ds = ShardedDataset(dataset)
    model = model or default_model_for(spec_of(ds.manifest))
    out = {"dataset": str(Path(dataset).resolve()), "model": model, "presets": list(presets),
           "steps": steps, "runs": []}
    for w in workers:
        cfg = build_run_config(model, presets, [*overrides, f"max_steps={steps}",
                                                f"log_every={steps}", f"ckpt_every={steps}",
                                                f"loader_workers={w}"])
        with tempfile.TemporaryDirectory() as tmp:
            run = train(cfg, dataset, Path(tmp) / "run", progress=False)
            row = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
        out["runs"].append({"loader_workers": w, "frames_per_s": round(row["tokens_per_s"]),
                            "step_s": round(row["step_s"], 6), "data_s": round(row["data_s"], 6),
                            "data_fraction": round(row["data_s"] / row["step_s"], 4)})
        out["batch_size"], out["seq_len"] = cfg.optim.batch_size, cfg.data.seq_len
    return out
