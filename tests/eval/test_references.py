"""The reference learners of the top-down rung (eval.references): by hand on a ring maze with a
known route, against the renderer, and as rows of ``l2world evaluate``."""

from dataclasses import replace

import numpy as np
import pytest

from helpers import tiny_topdown_raw
from l2world.data.format import ShardedDataset
from l2world.data.maze_sets import custom_name, get_spec, make_task
from l2world.data.maze_topdown import RAW_SCALE, generate_topdown
from l2world.data.revisits import recall_lag, recall_tag
from l2world.envs.maze.task import MazeSamplerConfig
from l2world.envs.maze.textures import make_textures
from l2world.envs.maze.topdown import FORWARD, RIGHT, TopDownView, window_cells
from l2world.eval.references import (MEMORIES, frame_cells, frame_references, ideal_errors,
                                     ideal_name, recall_errors, recall_name, reference_errors)
from l2world.data.batches import gather

TEX = make_textures(n=MazeSamplerConfig().n_textures, size=64)
N, SIDE = 41, 38  # a ring corridor one cell inside the border: 4 legs of 38 moves
LAP = 4 * (SIDE + 1)  # 156 steps: 38 forward and a right turn per leg
SCALE = np.full(75, RAW_SCALE)


def _ring_task():
    """A 41 x 41 maze whose only free cells are a ring, an object of a random colour on each
    (but the start), so that every 5 x 5 view of a lap is distinct."""
    grid = np.ones((N, N), int)
    grid[1, 1:N - 1] = grid[N - 2, 1:N - 1] = grid[1:N - 1, 1] = grid[1:N - 1, N - 2] = 0
    rng = np.random.default_rng(0)
    ring = [tuple(c) for c in np.argwhere(grid == 0) if tuple(c) != (1, 1)]
    objects = [(*c, *rng.integers(0, 256, 3)) for c in ring]
    base = make_task(0, custom_name(4, 60, 240, maze_size=9), 0, 9)
    return replace(base, grid=grid.tolist(), wall_texture=np.where(grid == 1, 0, -1).tolist(),
                   objects=[tuple(int(v) for v in o) for o in objects],
                   start=(1.5 * base.cell_size, 1.5 * base.cell_size, 0.0), task_id="")


def _two_laps():
    """obs [T, 75], action [T], pose [T, 3] of two clockwise laps of the ring from (1, 1)."""
    actions = ([FORWARD] * SIDE + [RIGHT]) * 8 + [FORWARD]
    pose, poses = np.array([1, 1, 0]), []
    dirs = {0: (0, 1), 1: (1, 0), 2: (0, -1), 3: (-1, 0)}
    for a in actions:
        poses.append(pose.copy())
        if a == FORWARD:
            pose[:2] += dirs[int(pose[2])]
        else:
            pose[2] = (pose[2] + 1) % 4
    poses = np.array(poses)
    view = TopDownView(_ring_task(), TEX, window=5, cell_px=1)
    obs = view.render(poses).reshape(len(poses), -1).astype(np.float32) / 255
    return obs, np.array(actions), poses


def test_ideal_learner_by_hand_on_a_three_cell_window():
    """Window 3, facing -row: a step forward shifts the view down a row and brings one new row
    into view, predicted by the mean colour of the 9 cells seen (0.2 + a remembered 0.6 row)."""
    o0 = np.array([[0.6] * 3, [0.2] * 3, [0.2] * 3])  # window rows: farthest ahead first
    o1 = np.array([[1.0] * 3, [0.6] * 3, [0.2] * 3])
    obs = np.repeat(np.stack([o0, o1])[..., None], 3, -1).reshape(2, 27)
    pose = np.array([[5, 5, 3], [4, 5, 3]])
    err = ideal_errors(obs, pose, 3, np.full(27, 0.3))
    const = (3 * 0.6 + 6 * 0.2) / 9
    expect = 3 * 3 * (const - 1.0) ** 2 / 27 / 0.09  # only the new row is wrong
    for w in MEMORIES:
        np.testing.assert_allclose(err[w], [expect])


def test_a_corridor_seen_one_lap_ago_is_exact_with_all_memory_not_with_100():
    obs, action, pose = _two_laps()
    err = ideal_errors(obs, pose, 5, SCALE)
    t = np.arange(len(obs) - 1) + 1  # the target o_t of each position
    lap2 = t >= LAP
    assert np.all(err[None][lap2] == 0)  # every cell of lap 2 was seen in lap 1
    assert err[None][~lap2].max() > 0
    mid_leg = lap2 & (action[:-1] == FORWARD) & ((t - LAP) % (SIDE + 1) < SIDE - 6)
    assert mid_leg.sum() > 100 and np.all(err[100][mid_leg] > 0)  # the new row: 156 steps old
    for small, large in ((1, 10), (10, 100), (100, None)):  # more memory never hurts
        assert np.all(err[large] <= err[small] + 1e-12)


def test_recall_learner_copies_what_followed_the_same_view_and_action():
    obs = np.array([[0.1], [0.5], [0.1], [0.9], [0.1]])  # A B A C A
    action = np.array([0, 1, 0, 1, 0])
    lag = recall_lag(obs, action)
    assert lag.tolist() == [-1, -1, 2, -1, 2]
    err = recall_errors(obs, lag, np.array([0.3]))
    # p = 2 recalls o_1 = B for o_3 = C; the others copy the last
    np.testing.assert_allclose(err, (np.array([0.4, -0.4, 0.4, -0.8]) / 0.3) ** 2)
    obs, action, pose = _two_laps()
    lag = recall_lag(obs, action)
    assert np.all(lag[:LAP] == -1) and np.all(lag[LAP:] == LAP)
    assert np.all(recall_tag(lag[LAP:]) == 2)  # "old"
    err = recall_errors(obs, lag, SCALE)
    assert np.all(err[LAP:] == 0) and err[:LAP].max() > 0


def test_stored_windows_are_the_map_at_window_cells(tmp_path):
    """Every generated cell colour is the renderer's map colour of the cell ``window_cells``
    places it on: the learner's geometry is the view's."""
    name = custom_name(4, 40, 160, maze_size=7)
    root = generate_topdown(name, tmp_path / "d", progress=False, view="topdown-raw", window=5)
    ds = ShardedDataset(root)
    b = gather(ds, np.arange(len(ds)), None, 0, ["obs", "pose", "env_index"])
    source = get_spec(name).env_source
    for obs, pose, e in zip(b["obs"], b["pose"], b["env_index"]):
        view = TopDownView(make_task(0, source, int(e), 7), TEX, window=5, cell_px=1)
        rows, cols = window_cells(pose, 5)
        colour = view.cells[0, rows + view.pad, cols + view.pad, 0, 0]  # [T, 25, 3] uint8
        np.testing.assert_array_equal(obs.reshape(len(obs), 25, 3),
                                      colour.astype(np.float32) / 255)


def test_reference_errors_take_every_trajectory_apart():
    obs, action, pose = _two_laps()
    out = reference_errors(np.stack([obs, obs[::-1]]), np.stack([action, action]),
                           np.stack([pose, pose[::-1]]), 5, SCALE)
    assert set(out) == {*(ideal_name(w) for w in MEMORIES), "mse_recall", "recall_lag"}
    assert all(v.shape == (2, len(obs) - 1) for v in out.values())
    np.testing.assert_array_equal(out["mse_ideal_all"][0], ideal_errors(obs, pose, 5, SCALE)[None])


def test_frame_references_are_the_cell_references_in_pixel_units():
    """Two laps drawn as 20 x 20 frames (4 px per cell): the frames' cells are the raw
    window, their pixel MSE is the raw references' normalised MSE times the scale squared, and
    an exact prediction scores the models' 100 dB."""
    obs, action, pose = _two_laps()
    frames = TopDownView(_ring_task(), TEX, window=5, cell_px=4).render(pose)[None]
    np.testing.assert_allclose(frame_cells(frames, 5)[0], obs, atol=1e-7)
    raw = reference_errors(obs[None], action[None], pose[None], 5, SCALE)
    out = frame_references(frames, action[None], pose[None], 5)
    for w in MEMORIES:
        np.testing.assert_allclose(out[ideal_name(w, "pixel_mse")],
                                   raw[ideal_name(w)] * RAW_SCALE ** 2, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(out[recall_name("pixel_mse")], raw["mse_recall"] * RAW_SCALE ** 2,
                               rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(out["recall_lag"], raw["recall_lag"])
    np.testing.assert_allclose(out["pixel_mse_copy_last"][0],
                               ((obs[1:] - obs[:-1]) ** 2).mean(-1), rtol=1e-6, atol=1e-12)
    exact = out["pixel_mse_ideal_all"] == 0
    assert exact.sum() > 100 and (out["psnr_ideal_all"][exact] == 100).all()
    lapped = out["psnr_ideal_all"][0, LAP + 10:] - out["psnr_ideal_w100"][0, LAP + 10:]
    assert (lapped >= 0).all() and (lapped > 0).any()  # a lap ago: exact only with all memory
    with pytest.raises(ValueError, match="not a 5 x 5-cell"):
        frame_cells(frames[..., :19, :19, :], 5)
    noisy = frames.copy()
    noisy[0, 3, 0, 1, 0] ^= 1  # one pixel off its cell's colour
    with pytest.raises(ValueError, match="not one flat colour per cell"):
        frame_cells(noisy, 5)


@pytest.mark.slow
def test_evaluate_writes_the_references_of_a_top_down_frame_set(tmp_path):
    """An image model on top-down frames: ``evaluate`` writes the pixel-MSE and PSNR
    references and recall lags, and the report draws them on the PSNR panel and splits the
    pixel MSE by recall tag."""
    from helpers import tiny_config
    from l2world.config import build
    from l2world.data.maze_sets import eval_name
    from l2world.eval.evaluate import evaluate
    from l2world.eval.results import read_results
    from l2world.report.report import report
    from l2world.report.tables import recall_tag_section
    from l2world.train.encode import encode_dataset
    from l2world.train.trainer import train
    from l2world.train.vae import train_vae
    from l2world.train.vae_config import PRESETS, VAETrainConfig
    name = custom_name(4, 40, 160, maze_size=7)
    data = generate_topdown(name, tmp_path / "d", progress=False, view="topdown", window=8)
    ev = generate_topdown(eval_name(name, "unseen"), tmp_path / "u", progress=False,
                          view="topdown", window=8)
    vae = train_vae(build(VAETrainConfig, PRESETS, ["tiny"], {"resolution": 32, "max_steps": 2}),
                    data, tmp_path / "vae", progress=False)
    latents = encode_dataset(vae, data, tmp_path / "z", progress=False)
    run = train(tiny_config("l2world-image", ("maze-tiny",), max_steps=2, threads=1), latents,
                tmp_path / "run", progress=False)
    path = evaluate(run, ev, tmp_path / "res", progress=False, contexts=(10,), horizons=(1,))
    res = read_results([path])
    ds = ShardedDataset(ev)
    b = gather(ds, np.arange(len(ds)), None, 0, ["frames", "action", "pose"])
    ref = frame_references(b["frames"], b["action"], b["pose"], 8)
    psnr = (res["metric"] == "psnr") & (res["k"] == 1)
    for metric, v in ref.items():
        sel = res["metric"] == metric
        assert sel.sum() == psnr.sum() == v.size  # one row per target, beside the model's
        order = np.lexsort((res["t"][sel], res["trajectory"][sel]))
        np.testing.assert_allclose(res["value"][sel][order], v.ravel())
    md = report([path], tmp_path / "rep").read_text()
    assert "Reference: ideal, all memory (`psnr_ideal_all`)" in md
    table = "\n".join(recall_tag_section(res, "psnr", t_min=1))
    assert "(`pixel_mse`)" in table and "| eval-unseen-" in table


@pytest.mark.slow
def test_evaluate_writes_the_references_of_a_top_down_raw_set(tmp_path):
    from l2world.eval.evaluate import evaluate
    from l2world.eval.results import read_results
    from l2world.report.report import report
    _, ev, run = tiny_topdown_raw(tmp_path)
    path = evaluate(run, ev, tmp_path / "res", progress=False, contexts=(10,), horizons=(1,))
    res = read_results([path])
    ds = ShardedDataset(ev)
    b = gather(ds, np.arange(len(ds)), None, 0, ["obs", "action", "pose"])
    ref = reference_errors(b["obs"], b["action"], b["pose"], 5, SCALE)
    copy = res["metric"] == "mse_copy_last"
    for metric, v in ref.items():
        sel = res["metric"] == metric
        assert sel.sum() == copy.sum() == v.size  # one row per target, beside copy-last
        order = np.lexsort((res["t"][sel], res["trajectory"][sel]))
        np.testing.assert_allclose(res["value"][sel][order], v.ravel())
        assert not res["seen"][sel].any()  # the unseen set's mazes
    # the recall learner is exact wherever the view and action recur
    rec = res["value"][res["metric"] == "mse_recall"]
    assert (rec == 0).any()
    # the report draws them beside copy-last and splits the error by recall tag
    md = report([path], tmp_path / "rep").read_text()
    assert "Reference: ideal, all memory (`mse_ideal_all`)" in md
    assert "## Error by recall tag (T >= 101)" not in md  # 40 steps: no target at T >= 101
    from l2world.report.tables import recall_tag_section
    table = "\n".join(recall_tag_section(res, "mse", t_min=1))
    assert "| eval-unseen-" in table and table.count("%") >= 3
