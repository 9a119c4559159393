"""The reference learners of the top-down maze rung, computed from the dataset alone (no model),
in the units of the model's ``mse``: mean over the D = window^2 x 3 cell colours of
((o_hat - o) / sigma_d)^2, sigma the spec's ``obs_scale`` (0.3).

- **Ideal map learner with memory w** (metric ``mse_ideal_w<w>``, ``mse_ideal_all``): it knows
  its pose (the stored ``pose``; a model could infer it from the actions and the views), places
  every cell of a window on its grid cell (``envs.maze.topdown.window_cells``, the renderer's
  geometry), and predicts o_{t+1} from o_{t-w+1..t} and the pose of t+1: every cell of the next
  window that it saw within those w frames takes its latest seen colour (exact: the maze does not
  change), every other cell the best constant given the maze's colours seen so far, the mean
  colour of the distinct cells seen in o_1..o_t (the palette of a maze is two or three colours,
  learnt from the first frames, so the constant uses the whole past at every w: w is about
  *where* things are).
- **Recall learner** (``mse_recall``): o_{s+1} for the most recent earlier step s < t with the
  same (window, action) as (o_t, a_t) (``data.revisits.recall_lag``), else copy-last.

Both are per target [N, T - 1], position p = 0..T-2 (0-based) predicting o_{p+1}, which
``evaluate`` writes at t = p + 1 beside ``mse_copy_last``; with them the target's recall lag
(metric ``recall_lag``: t - s, -1 where no earlier step matches), from which
``data.revisits.recall_tag`` gives new / recent / old.

On top-down frame sets (``--view topdown``) a frame is the same window drawn with one flat
colour per cell (``envs.maze.topdown._patch``), so the same learners run on its cells
(``frame_cells``) and score in the image model's frame units (``frame_references``): pixel MSE
in [0, 1] (``pixel_mse_ideal_w<w>``, ``pixel_mse_recall``, ``pixel_mse_copy_last``: over a frame
of equal-sized flat cells, the pixel MSE is the cells' MSE) and per-frame PSNR with the model's
definition (``psnr_ideal_w<w>``, ``psnr_recall``: peak 1, MSE clamped at 1e-10, i.e. 100 dB for
an exact frame).
"""

from __future__ import annotations

import numpy as np

from l2world.data.revisits import OLD_LAG, TAGS, recall_lag, recall_tag
from l2world.envs.maze.topdown import window_cells
from l2world.eval.stats import mean_ci, per_env_mean

MEMORIES = (1, 10, 100, None)  # w of the ideal map learner; None: everything seen
LAG = "recall_lag"


def ideal_name(w: int | None, of: str = "mse") -> str:
    return f"{of}_ideal_all" if w is None else f"{of}_ideal_w{w}"


def recall_name(of: str = "mse") -> str:
    return f"{of}_recall"


RECALL = recall_name()


def ideal_errors(obs: np.ndarray, pose: np.ndarray, window: int, scale: np.ndarray,
                 memories=MEMORIES) -> dict[int | None, np.ndarray]:
    """obs [T, window^2 x 3] cell colours of one trajectory, pose [T, 3] -> {w: [T - 1]}: the
    ideal map learner's error of o_{p+1}, p = 0..T-2 (module docstring)."""
    T, C = len(obs), window * window
    colour = np.asarray(obs, np.float64).reshape(T * C, 3)
    rows, cols = window_cells(pose, window)
    rows, cols = rows - rows.min(), cols - cols.min()
    cell = (rows * (cols.max() + 1) + cols).ravel()  # [T * C] maze cell of each window cell
    time = np.repeat(np.arange(T), C)
    order = np.lexsort((time, cell))  # by cell, then by time: a cell's sightings in a row
    again = np.zeros(T * C, bool)
    again[1:] = cell[order[1:]] == cell[order[:-1]]
    prev = np.full(T * C, -1)  # flat index of the previous sighting of the same cell
    prev[order[again]] = order[np.nonzero(again)[0] - 1]
    gap = np.where(prev >= 0, time - time[np.maximum(prev, 0)], np.iinfo(np.int64).max)
    first = order[~again]  # each cell's first sighting: the palette seen so far
    sums = np.zeros((T, 3))
    np.add.at(sums, time[first], colour[first])
    counts = np.bincount(time[first], minlength=T)
    seen_sum, seen_n = np.cumsum(sums, 0), np.cumsum(counts)
    const = np.where(seen_n[:, None] > 0, seen_sum / np.maximum(seen_n, 1)[:, None], 0.5)
    inv = 1.0 / np.asarray(scale, np.float64).reshape(C, 3) ** 2
    target = colour.reshape(T, C, 3)[1:]
    remembered = colour[np.maximum(prev, 0)].reshape(T, C, 3)[1:]
    gap = gap.reshape(T, C)[1:]
    guess = const[:-1, None, :]  # the constant of o_{p+1} comes from o_1..o_p
    out = {}
    for w in memories:
        known = (gap <= (T if w is None else w))[..., None]
        pred = np.where(known, remembered, guess)
        out[w] = (((pred - target) ** 2) * inv).mean(axis=(1, 2))
    return out


def recall_errors(obs: np.ndarray, lag: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """obs [T, D], lag [T] (``recall_lag``) -> [T - 1]: the error of predicting o_{p+1} by
    o_{p - lag_p + 1} (what followed the matching step), or by o_p where nothing matches."""
    obs = np.asarray(obs, np.float64)
    p = np.arange(len(obs) - 1)
    src = np.where(lag[:-1] > 0, p - lag[:-1] + 1, p)
    return (((obs[src] - obs[p + 1]) / np.asarray(scale, np.float64)) ** 2).mean(-1)


def reference_errors(obs: np.ndarray, action: np.ndarray, pose: np.ndarray, window: int,
                     scale: np.ndarray, of: str = "mse") -> dict[str, np.ndarray]:
    """obs [N, T, D], action [N, T], pose [N, T, 3] -> {metric: [N, T - 1]}: every ideal
    learner of MEMORIES, the recall learner (named as references of metric ``of``), and
    ``recall_lag`` of each target (as float)."""
    out: dict[str, list] = {ideal_name(w, of): [] for w in MEMORIES}
    out[recall_name(of)], out[LAG] = [], []
    for o, a, q in zip(obs, action, pose):
        for w, err in ideal_errors(o, q, window, scale).items():
            out[ideal_name(w, of)].append(err)
        lag = recall_lag(o, a)
        out[recall_name(of)].append(recall_errors(o, lag, scale))
        out[LAG].append(lag[:-1].astype(np.float64))
    return {k: np.stack(v) for k, v in out.items()}


def frame_cells(frames: np.ndarray, window: int) -> np.ndarray:
    """uint8 top-down frames [N, T, R, R, 3] -> float64 [N, T, window^2 x 3] in [0, 1]: each
    cell's colour, read at its patch's centre; a frame that is not flat per cell (another
    renderer, a first-person frame) is refused."""
    R = frames.shape[-2]
    px = R // window
    if px * window != R or frames.shape[-3] != R:
        raise ValueError(f"frames of {frames.shape[-3]} x {R} pixels are not a {window} x "
                         f"{window}-cell top-down window")
    cells = frames[..., px // 2::px, px // 2::px, :]
    if not np.array_equal(np.repeat(np.repeat(cells, px, -3), px, -2), frames):
        raise ValueError("the frames are not one flat colour per cell: not top-down frames of "
                         "this window (envs.maze.topdown)")
    return cells.reshape(*frames.shape[:2], -1).astype(np.float64) / 255


def psnr_of(mse: np.ndarray) -> np.ndarray:
    """Per-frame PSNR (dB, peak 1) of a pixel MSE, as the models compute it (models/vae.py)."""
    return 10 * np.log10(1.0 / np.maximum(mse, 1e-10))


def frame_references(frames: np.ndarray, action: np.ndarray, pose: np.ndarray, window: int
                     ) -> dict[str, np.ndarray]:
    """uint8 top-down frames [N, T, R, R, 3], action [N, T], pose [N, T, 3] -> {metric:
    [N, T - 1]}: the learners of ``reference_errors`` on the frames' cells, as pixel MSE and
    PSNR, the data's copy-last in pixel MSE, and ``recall_lag`` (module docstring)."""
    cells = frame_cells(frames, window)
    out = reference_errors(cells, action, pose, window, np.ones(cells.shape[-1]), "pixel_mse")
    out["pixel_mse_copy_last"] = ((cells[:, 1:] - cells[:, :-1]) ** 2).mean(-1)
    learners = [ideal_name(w, "pixel_mse") for w in MEMORIES] + [recall_name("pixel_mse")]
    for name in learners:
        out["psnr" + name[len("pixel_mse"):]] = psnr_of(out[name])
    return out


def lag_of_rows(res: dict, rows: np.ndarray) -> np.ndarray:
    """The ``recall_lag`` of the target of each row (same model group, trajectory and t;
    NaN where the results hold none)."""
    lag = np.nonzero(res["metric"] == LAG)[0]
    out = np.full(len(rows), np.nan)
    if not len(lag):
        return out
    t_max = int(max(res["t"][lag].max(), res["t"][rows].max())) + 1
    n_traj = int(max(res["trajectory"][lag].max(), res["trajectory"][rows].max())) + 1
    key = lambda r: (res["group"][r] * n_traj + res["trajectory"][r]) * t_max + res["t"][r]  # noqa: E731
    lk, rk = key(lag), key(rows)
    order = np.argsort(lk, kind="stable")
    at = np.minimum(np.searchsorted(lk[order], rk), len(lk) - 1)
    hit = lk[order][at] == rk
    out[hit] = res["value"][lag][order][at][hit]
    return out


def error_by_tag(res: dict, metric: str, model: str, dataset: str, t_min: int = 1,
                 old_lag: int = OLD_LAG) -> dict[str, dict] | None:
    """{tag: {"per_env": {env: mean}, "mean", "ci", "n_envs", "fraction"}} of ``metric`` (k = 1)
    of one run on one set over targets t >= t_min, split by recall tag (TAGS); None without
    ``recall_lag`` rows."""
    rows = np.nonzero((res["metric"] == metric) & (res["model"] == model)
                      & (res["dataset"] == dataset) & (res["k"] == 1) & (res["t"] >= t_min))[0]
    if not len(rows):
        return None
    lag = lag_of_rows(res, rows)
    if np.isnan(lag).all():
        return None
    rows, lag = rows[~np.isnan(lag)], lag[~np.isnan(lag)]
    tag = recall_tag(lag.astype(np.int64), old_lag)
    out = {}
    for i, name in enumerate(TAGS):
        sel = rows[tag == i]
        envs, means = per_env_mean(res["env_id"][sel], res["value"][sel])
        mean, ci = mean_ci(means)
        out[name] = {"per_env": dict(zip(envs.tolist(), means.tolist())), "mean": mean,
                     "ci": ci, "n_envs": len(envs), "fraction": len(sel) / len(rows)}
    return out
