"""Long-form results files: one row per (model, dataset, env, trajectory, T, k, metric).
Tables, figures and reports are built from these files alone (docs/metrics.md has the schema).

``l2world evaluate`` writes Parquet (``*.parquet``, through pyarrow: columnar, zstd, string
columns dictionary-encoded), one file per (run, checkpoint step, dataset, eval seed), written
under a temporary name and renamed when complete (``ResultsWriter``). The older gzip CSV
(``*.csv.gz``, ``write_rows``; still written by the theory lab) is read as well: its rows get
step and seed -1 and k = 1 (k = -1 for per-env rows).
"""

from __future__ import annotations

import glob
import gzip
import io
import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from l2world.atomic import replace_durably
from l2world.errors import L2WorldError


class ResultsError(L2WorldError):
    """A results path that is missing, partial or not an l2world results file."""


COLUMNS = ("model", "train_set", "dataset", "env_id", "seen", "trajectory", "t", "metric", "value")
STRINGS = ("model", "train_set", "dataset", "metric", "env_id")
_DICT = pa.dictionary(pa.int32(), pa.string())
SCHEMA = pa.schema([
    ("model", _DICT), ("train_set", _DICT), ("dataset", _DICT), ("step", pa.int64()),
    ("seed", pa.int64()), ("env_id", _DICT), ("seen", pa.bool_()),
    ("trajectory", pa.int64()), ("t", pa.int64()), ("k", pa.int32()), ("metric", _DICT),
    ("value", pa.float64())])
SUFFIXES = (".parquet", ".csv.gz")


class ResultsWriter:
    """Rows of one (model, train_set, dataset, step, seed), appended in batches to
    ``PATH.tmp<pid>``; ``commit()`` renames the finished file to PATH (so a killed evaluation
    leaves no results file), ``abort()`` removes it."""

    def __init__(self, path: Path, model: str, train_set: str, dataset: str, step: int,
                 seed: int, flush_rows: int = 1 << 20):
        self.path, self.flush_rows = Path(path), flush_rows
        self.tmp = self.path.with_name(f"{self.path.name}.tmp{os.getpid()}")
        self.const = {"model": model, "train_set": train_set, "dataset": dataset}
        self.step, self.seed = int(step), int(seed)
        self.names: dict[str, dict[str, int]] = {"metric": {}, "env_id": {}}
        self.parts: list[dict] = []
        self.n_buffered = 0
        self.writer: pq.ParquetWriter | None = None

    def add(self, env_id, seen, trajectory, t, k, metric: str, value) -> None:
        """Rows of one metric: 1-D arrays of equal length (k and t may be scalars)."""
        value = np.asarray(value, dtype=np.float64)
        n = len(value)
        col = lambda v, dt: np.broadcast_to(np.asarray(v, dtype=dt), (n,))  # noqa: E731
        self.parts.append({"env_id": self._intern("env_id", env_id, n), "seen": col(seen, bool),
                           "trajectory": col(trajectory, np.int64), "t": col(t, np.int64),
                           "k": col(k, np.int32), "metric": self._intern("metric", metric, n),
                           "value": value})
        self.n_buffered += n
        if self.n_buffered >= self.flush_rows:
            self._flush()

    def _intern(self, column: str, values, n: int) -> np.ndarray:
        """Values (a scalar or [n]; ids or names) -> int32 codes [n] into this file's
        dictionary of ``column`` (the names are str(value))."""
        names = self.names[column]
        if np.ndim(values) == 0:
            return np.full(n, names.setdefault(str(values), len(names)), np.int32)
        uniq, inv = np.unique(np.asarray(values), return_inverse=True)
        codes = np.array([names.setdefault(str(u), len(names)) for u in uniq.tolist()], np.int32)
        return codes[inv.ravel()] if len(uniq) else np.zeros(0, np.int32)

    def _flush(self) -> None:
        if not self.parts:
            return
        cat = {c: np.concatenate([p[c] for p in self.parts]) for c in self.parts[0]}
        n = len(cat["value"])
        const = lambda s: pa.DictionaryArray.from_arrays(  # noqa: E731
            pa.array(np.zeros(n, np.int32)), pa.array([s]))
        cols = {**{c: const(v) for c, v in self.const.items()},
                "step": pa.array(np.full(n, self.step)), "seed": pa.array(np.full(n, self.seed)),
                **{c: pa.array(cat[c]) for c in ("seen", "trajectory", "t", "k")},
                **{c: pa.DictionaryArray.from_arrays(pa.array(cat[c]),
                                                     pa.array(list(self.names[c]), pa.string()))
                   for c in ("metric", "env_id")},
                "value": pa.array(cat["value"])}
        table = pa.table([cols[f.name] for f in SCHEMA], schema=SCHEMA)
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.tmp, SCHEMA, compression="zstd")
        self.writer.write_table(table)
        self.parts, self.n_buffered = [], 0

    def commit(self) -> Path:
        if self.writer is None and not self.parts:
            self.parts.append({c: np.zeros(0, d) for c, d in (
                ("env_id", np.int32), ("seen", bool), ("trajectory", np.int64), ("t", np.int64),
                ("k", np.int32), ("metric", np.int32), ("value", np.float64))})
        self._flush()
        self.writer.close()
        replace_durably(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.close()
        self.tmp.unlink(missing_ok=True)


def check_run_name(out: Path, name: str, run: Path) -> None:
    """Refuse results of ``run`` in ``out`` under the name ``name`` when ``out`` holds results
    of another run directory of that name that still exists: results files are keyed by the
    run's name (``<run>__<dataset>__step...``), so the second would overwrite the first's. The
    run of each file is the ``run_dir`` of its ``.json`` (files written before it: any run)."""
    run = str(Path(run).resolve())
    for info in Path(out).glob(f"{glob.escape(name)}__*.json"):
        try:
            meta = json.loads(info.read_text())
        except (OSError, ValueError):  # being written, or not a results file's
            continue
        other = meta.get("run_dir") if meta.get("model") == name else None
        if other and other != run and Path(other).is_dir():
            raise ResultsError(f"{out}: holds results of another run named {name!r} "
                               f"({other}); evaluate {run} into another --out")


def write_rows(path: Path, model: str, train_set: str, dataset: str, env_id, seen, trajectory,
               t, metric: str, value, mode: str = "wt") -> None:
    """The gzip CSV format: append (mode "at") or write rows; 1-D arrays of equal length."""
    env_id, seen, trajectory, t, value = map(np.asarray, (env_id, seen, trajectory, t, value))
    prefix = f"{model},{train_set},{dataset},"
    with gzip.open(path, mode, compresslevel=3) as f:
        if mode.startswith("w"):
            f.write(",".join(COLUMNS) + "\n")
        f.writelines(f"{prefix}{e},{int(s)},{j},{tt},{metric},{v:.6g}\n"
                     for e, s, j, tt, v in zip(env_id.tolist(), seen.tolist(),
                                               trajectory.tolist(), t.tolist(), value.tolist()))


def _read_csv(path: Path) -> dict:
    """{column: array} with strings as integer codes plus "<col>_names" lists."""
    with gzip.open(path, "rt") as f:
        header = f.readline().strip().split(",")
        if tuple(header) != COLUMNS:
            raise ResultsError(f"{path}: not an l2world results file (header {header})")
        data = np.atleast_1d(np.genfromtxt(io.StringIO(f.read()), delimiter=",", dtype=None,
                                           encoding="utf-8", names=COLUMNS))
    out = {c: data[c] for c in COLUMNS if c not in STRINGS}
    for c in STRINGS:  # env ids too: numbers in cart-pole files, names in the theory lab's
        names, out[c] = np.unique(data[c].astype(str), return_inverse=True)
        out[c + "_names"] = names.tolist()
    n = len(data)
    out["step"] = out["seed"] = np.full(n, -1, np.int64)
    out["k"] = np.where(out["t"] >= 0, 1, -1).astype(np.int32)
    return out


def _codes(col: pa.ChunkedArray) -> tuple[np.ndarray, list[str]]:
    """A dictionary column's (codes [n] into one list of names, the names)."""
    if not pa.types.is_dictionary(col.type):
        col = col.dictionary_encode()
    col = col.unify_dictionaries()
    if not col.num_chunks:
        return np.zeros(0, np.int64), []
    names = col.chunk(0).dictionary.to_pylist()
    if len(names) == 1:  # the usual run, dataset, train set columns: constant
        return np.zeros(len(col), np.int64), names
    return pa.concat_arrays([c.indices for c in col.chunks]).to_numpy(), names


def _read_parquet(path: Path) -> dict:
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as e:
        raise ResultsError(f"{path}: not a readable Parquet results file ({e})") from None
    missing = [f.name for f in SCHEMA if f.name not in table.column_names]
    if missing:
        raise ResultsError(f"{path}: not an l2world results file (no column "
                           f"{', '.join(missing)})")
    out = {}
    for c in table.column_names:
        if c in STRINGS:
            out[c], out[c + "_names"] = _codes(table.column(c))
        else:
            out[c] = table.column(c).to_numpy()
    return out


def read_results(paths) -> dict[str, np.ndarray]:
    """Columns of one or more results files (Parquet or gzip CSV), concatenated: strings as
    object arrays (env ids too), plus ``group``, an int per row naming its (model, train_set,
    dataset), and ``env_code``, the env id as an int (for fast grouping).
    Where one run appears with several checkpoint steps or eval seeds, its ``model`` becomes
    ``run@<step>`` (and ``/seed<seed>``), so that they stay apart in every table and curve."""
    files = [(_read_parquet if Path(p).name.endswith(".parquet") else _read_csv)(Path(p))
             for p in paths]
    keys: dict[tuple, int] = {}  # (model, train_set, dataset, step, seed) -> group id
    group = []
    for f in files:
        n_str = [len(f[c + "_names"]) or 1 for c in STRINGS[:3]]
        step, seed = np.asarray(f["step"], np.int64), np.asarray(f["seed"], np.int64)
        combo = (f["model"] * n_str[1] + f["train_set"]) * n_str[2] + f["dataset"]
        if len(step) and (step.min() != step.max() or seed.min() != seed.max()):
            combo = np.unique(np.stack([combo, step, seed], 1), axis=0, return_inverse=True)[1]
        if len(combo) and combo.min() == combo.max():  # one group: skip the sort
            first, inv = np.zeros(1, np.int64), np.zeros(len(combo), np.int64)
        else:
            _, first, inv = np.unique(combo, return_index=True, return_inverse=True)
        ids = np.array([keys.setdefault(
            (f["model_names"][f["model"][i]], f["train_set_names"][f["train_set"][i]],
             f["dataset_names"][f["dataset"][i]], int(step[i]), int(seed[i])), len(keys))
            for i in first], dtype=np.int64)
        group.append(ids[inv.ravel()] if len(ids) else np.zeros(0, np.int64))
    runs: dict[str, set] = {}
    for m, _, _, step, seed in keys:
        runs.setdefault(m, set()).add((step, seed))
    labels = []
    for m, train_set, dataset, step, seed in keys:
        label = m
        if len(runs[m]) > 1:
            label += f"@{step}" + (f"/seed{seed}" if len({s for _, s in runs[m]}) > 1 else "")
        labels.append((label, train_set, dataset))
    out = {"group": _cat(group, np.int64)}
    table = np.array(labels, dtype=object).reshape(-1, 3)
    for j, c in enumerate(STRINGS[:3]):
        out[c] = table[out["group"], j]
    for c in ("metric", "env_id"):
        out[c] = _cat([np.array(f[c + "_names"], dtype=object).reshape(-1)[f[c]]
                       for f in files], object)
    env_ids: dict[str, int] = {}  # env ids as ints, the same over all files: fast grouping
    out["env_code"] = _cat([np.array([env_ids.setdefault(e, len(env_ids))
                                      for e in f["env_id_names"]], np.int64)[f["env_id"]]
                            for f in files], np.int64)
    for c in ("step", "seed", "seen", "trajectory", "t", "k", "value"):
        out[c] = _cat([f[c] for f in files], np.int64)
    return out


def _cat(parts: list, empty_dtype) -> np.ndarray:
    if len(parts) == 1:
        return parts[0]
    return np.concatenate(parts) if parts else np.zeros(0, empty_dtype)


def _partial(name: str) -> bool:
    return any(f"{s}.tmp" in name for s in SUFFIXES)


def result_files(paths) -> list[Path]:
    """Expand directories into the results files they hold (Parquet and gzip CSV)."""
    files = []
    for p in map(Path, paths):
        if p.is_dir():
            files.extend(sorted(f for s in SUFFIXES for f in p.glob(f"*{s}")))
            for part in sorted(f for f in p.iterdir() if _partial(f.name)):
                print(f"note: ignoring {part}: a partial results file of an evaluation that was "
                      "killed or is still running")
        elif _partial(p.name):
            raise ResultsError(f"{p}: a partial results file (its evaluation did not finish); "
                               "rerun the evaluation")
        elif p.exists():
            files.append(p)
        else:
            raise ResultsError(f"{p}: no such results file or directory")
    if not files:
        raise ResultsError(f"no results files (*.parquet, *.csv.gz) in "
                           f"{', '.join(map(str, paths))}")
    return files
