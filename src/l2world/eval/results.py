"""Long-form results files (``*.csv.gz``): one row per (model, dataset, env, trajectory, t,
metric). Tables, figures and reports are built from these files alone (docs/metrics.md)."""

from __future__ import annotations

import gzip
import io
from pathlib import Path

import numpy as np

from l2world.errors import L2WorldError

class ResultsError(L2WorldError):
    """A results path that is missing, partial or not an l2world results file."""


COLUMNS = ("model", "train_set", "dataset", "env_id", "seen", "trajectory", "t", "metric", "value")


def write_rows(path: Path, model: str, train_set: str, dataset: str, env_id, seen, trajectory,
               t, metric: str, value, mode: str = "wt") -> None:
    """Append (mode "at") or write rows; the array arguments are 1-D and of equal length."""
    env_id, seen, trajectory, t, value = map(np.asarray, (env_id, seen, trajectory, t, value))
    prefix = f"{model},{train_set},{dataset},"
    with gzip.open(path, mode, compresslevel=3) as f:
        if mode.startswith("w"):
            f.write(",".join(COLUMNS) + "\n")
        f.writelines(f"{prefix}{e},{int(s)},{j},{tt},{metric},{v:.6g}\n"
                     for e, s, j, tt, v in zip(env_id.tolist(), seen.tolist(),
                                               trajectory.tolist(), t.tolist(), value.tolist()))


def read_results(paths) -> dict[str, np.ndarray]:
    """Columns of one or more results files, concatenated (strings as object arrays)."""
    cols = {c: [] for c in COLUMNS}
    for path in paths:
        path = Path(path)
        with gzip.open(path, "rt") as f:
            header = f.readline().strip().split(",")
            if tuple(header) != COLUMNS:
                raise ResultsError(f"{path}: not an l2world results file (header {header})")
            data = np.genfromtxt(io.StringIO(f.read()), delimiter=",", dtype=None,
                                 encoding="utf-8", names=COLUMNS)
        data = np.atleast_1d(data)
        for c in COLUMNS:
            cols[c].append(data[c])
    out = {c: np.concatenate(v) if v else np.array([]) for c, v in cols.items()}
    for c in ("model", "train_set", "dataset", "metric"):
        out[c] = out[c].astype(str).astype(object)
    return out


def result_files(paths) -> list[Path]:
    """Expand directories into the results files they hold."""
    files = []
    for p in map(Path, paths):
        if p.is_dir():
            files.extend(sorted(p.glob("*.csv.gz")))
            for part in sorted(p.glob("*.csv.gz.tmp*")):
                print(f"note: ignoring {part}: a partial results file of an evaluation that was "
                      "killed or is still running")
        elif ".csv.gz.tmp" in p.name:
            raise ResultsError(f"{p}: a partial results file (its evaluation did not finish); "
                               "rerun the evaluation")
        elif p.exists():
            files.append(p)
        else:
            raise ResultsError(f"{p}: no such results file or directory")
    if not files:
        raise ResultsError(f"no results files (*.csv.gz) in {', '.join(map(str, paths))}")
    return files
