"""Reading speed of results files (docs/metrics.md, "Results files"): N rows of one model and
set written through ``ResultsWriter`` (Parquet), then read by ``read_results`` and by pyarrow
alone; and 0.5M rows of the older gzip CSV for comparison.

    OMP_NUM_THREADS=1 python benchmark/eval_read.py [N_ROWS=20000000]
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from l2world.eval.results import ResultsWriter, read_results, write_rows


def main(n_rows: int = 20_000_000, per: int = 1_000_000) -> None:
    d = Path(tempfile.mkdtemp())
    rng = np.random.default_rng(0)
    w = ResultsWriter(d / "r.parquet", "run", "train", "eval", 100, 0)
    t0 = time.perf_counter()
    for i in range(n_rows // per):  # 500 envs x 10 trajectories, T up to 1000
        traj = rng.integers(0, 5000, per)
        w.add(traj // 10, traj % 2, traj, rng.integers(1, 1000, per), 1 + i % 4,
              ["psnr", "ssim"][i % 2], rng.random(per))
    w.commit()
    t_write = time.perf_counter() - t0
    t0 = time.perf_counter()
    pq.read_table(d / "r.parquet")
    t_arrow = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = read_results([d / "r.parquet"])
    t_read = time.perf_counter() - t0
    size = (d / "r.parquet").stat().st_size / 1e6
    print(f"parquet: {n_rows:,} rows, {size:.0f} MB; write {t_write:.1f} s; read_table "
          f"{t_arrow:.2f} s; read_results {t_read:.2f} s ({n_rows / t_read / 1e6:.2f}M rows/s)")
    m = 500_000
    write_rows(d / "r.csv.gz", "run", "train", "eval", res["env_id"][:m], res["seen"][:m],
               res["trajectory"][:m], res["t"][:m], "psnr", res["value"][:m])
    t0 = time.perf_counter()
    read_results([d / "r.csv.gz"])
    t_csv = time.perf_counter() - t0
    print(f"csv.gz: {m:,} rows; read_results {t_csv:.2f} s ({m / t_csv / 1e6:.3f}M rows/s)")


if __name__ == "__main__":
    main(*map(int, sys.argv[1:2]))
