"""Prediction strips: forked k-step rollouts equal a naive re-run of each prefix, k = 1 equals
the evaluator's one-step PSNR, the worst cases are the lowest-PSNR trajectories, and models or
data without frames are refused. The tests on trained image models share one session fixture
(conftest.py, ~15 s here) and are marked slow."""

import json

import numpy as np
import pytest
import torch
from PIL import Image

from helpers import tiny_config, tiny_dataset, tiny_topdown_raw
from l2world.cli import main
from l2world.data.format import ShardedDataset
from l2world.eval.results import read_results, result_files
from l2world.models.vae import frames_to_input, psnr
from l2world.report.strips import Pictures, StripsConfig, StripsError, rollouts, strips
from l2world.data.batches import gather, to_tensors
from l2world.runs import load_run
from l2world.train.trainer import train


def _inputs(model, dataset, idx):
    b = gather(ShardedDataset(dataset), np.asarray(idx), None, 0, ["frames", "action"])
    return model.prepare_inputs(to_tensors(b, "cpu"))


@torch.no_grad()
def _naive(model, x, T, k):
    """The definition, without forks: a fresh state fed o_1..o_T, then its own predictions."""
    state = None
    for t in range(T):
        pred, state = model.step({key: v[:, t] for key, v in x.items()}, state)
    frames, scores = [], []
    for j in range(k):
        img = model.vae.decode(pred)
        scores.append(psnr(img, frames_to_input(x["frames"][:, T + j])))
        frames.append((img.clamp(0, 1) * 255).round().to(torch.uint8).movedim(-3, -1))
        pred, state = model.step(model.as_input(pred, {"action": x["action"][:, T + j]}), state)
    return torch.stack(frames, 1).numpy(), torch.stack(scores, 1).numpy()


@pytest.mark.slow
def test_forked_rollouts_equal_a_naive_rerun_of_each_prefix(image_runs):
    model, _ = load_run(image_runs["runs"][0])
    x = _inputs(model, image_runs["data"]["eval"], [0, 3, 5])
    frames, scores = rollouts(model, x, [1, 7, 15], 6)
    assert frames.shape == (3, 3, 6, 32, 32, 3) and frames.dtype == np.uint8
    for i, T in enumerate([1, 7, 15]):
        f, s = _naive(model, x, T, 6)
        np.testing.assert_array_equal(frames[:, i], f)
        np.testing.assert_allclose(scores[:, i], s, rtol=1e-5)
    # autoregressive: beyond k = 1 the frames differ from the teacher-forced ones
    forced = _naive(model, x, 8, 1)[0][:, 0]
    assert not np.array_equal(frames[:, 1, 1], forced)


@pytest.mark.slow
def test_k1_equals_the_evaluators_one_step_psnr(image_runs):
    info = json.loads((image_runs["results"] /
                       "strips__eval-seen-custom-e2-n9-l24.json").read_text())
    res = read_results(result_files([image_runs["results"]]))
    sel = res["metric"] == "psnr"
    if "k" in res:
        sel &= res["k"] == 1
    for case in info["cases"]:
        for run, per_t in case["psnr"].items():
            for T, per_k in zip(info["t"], per_t):
                row = sel & (res["model"] == run) & (res["trajectory"] == case["trajectory"]) \
                    & (res["t"] == T)
                assert row.sum() == 1
                assert per_k[0] == pytest.approx(res["value"][row][0], abs=2e-3)


@pytest.mark.slow
def test_the_worst_cases_are_the_lowest_psnr_trajectories(image_runs, tmp_path):
    worst = json.loads((image_runs["results"] /
                        "strips__eval-seen-custom-e2-n9-l24.json").read_text())
    every = json.loads(strips(image_runs["runs"], image_runs["data"]["eval"], tmp_path,
                              StripsConfig(t=(1, 10), k=8, n=16, pick="first")).read_text())
    assert [c["trajectory"] for c in every["cases"]] == list(range(16))
    mean = {c["trajectory"]: c["mean_psnr"] for c in every["cases"]}
    lowest = sorted(mean, key=mean.get)[:2]
    assert [c["trajectory"] for c in worst["cases"]] == lowest
    for case in worst["cases"]:
        per = np.array([case["psnr"][r] for r in ("runA", "runB")])  # [models, T, k]
        assert per.shape == (2, 2, 8)
        assert case["mean_psnr"] == pytest.approx(per.mean(), abs=1e-3)
    gif = Image.open(image_runs["results"] / worst["gif"])
    assert gif.n_frames == 8
    png = Image.open(image_runs["results"] / worst["png"])
    assert png.width > 2 * 8 * 64 and png.height > 2 * 3 * 64  # 2 cases x 3 rows, 2 x 8 tiles


@pytest.fixture
def raw_run(tmp_path):
    raw_set = tiny_dataset(tmp_path)
    return raw_set, train(tiny_config("l2world-raw", ("cartpole", "tiny"), max_steps=1), raw_set,
                          tmp_path / "raw", progress=False)


def test_strips_refuse_data_without_frames_and_bad_settings(raw_run, tmp_path, capsys):
    raw_set, raw = raw_run
    assert main(["strips", "--run", str(raw), "--dataset", str(raw_set),
                 "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "need a frame set" in err and str(raw_set) in err
    for bad, match in (({"pick": "best"}, "pick"), ({"k": 0}, "must be >= 1"),
                       ({"t": (0, 10)}, "T must be >= 1")):
        with pytest.raises(StripsError, match=match):
            StripsConfig(**bad)
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_strips_refuse_models_without_frames_and_impossible_t(image_runs, raw_run, tmp_path):
    _, raw = raw_run
    with pytest.raises(StripsError, match="raw: model l2world-raw predicts no frames"):
        strips([image_runs["runs"][0], raw], image_runs["data"]["eval"], tmp_path / "s")
    with pytest.raises(StripsError, match=r"24 steps hold no T in \[17, 100\].*T \+ k <= 24"):
        strips(image_runs["runs"][:1], image_runs["data"]["eval"], tmp_path / "s",
               StripsConfig(t=(17, 100), k=8))
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_strips_of_a_top_down_raw_set_draw_the_window_cells(tmp_path):
    _, ev, run = tiny_topdown_raw(tmp_path)
    info = json.loads(strips([run], ev, tmp_path / "s", StripsConfig(t=(1, 10), k=3, n=2,
                                                                      search=4)).read_text())
    png = Image.open(tmp_path / "s" / info["png"])
    assert png.width > 100 and len(info["cases"]) == 2
    # k = 1 PSNR by hand: the prediction in observation units, clipped to [0, 1]
    model, _ = load_run(run)
    c = info["cases"][0]
    b = gather(ShardedDataset(ev), np.array([c["trajectory"]]), None, 0, ["obs", "action"])
    x = model.prepare_inputs(to_tensors(b, "cpu"))
    state = None
    with torch.no_grad():
        for t in range(10):
            pred, state = model.step({key: v[:, t] for key, v in x.items()}, state)
    o_hat = (pred * model.codec.obs_scale + model.codec.obs_mean).clamp(0, 1)
    mse = ((o_hat - x["obs"][:, 10]) ** 2).mean()
    assert abs(c["psnr"]["run"][1][0] - float(10 * torch.log10(1 / mse))) < 1e-3
    frames, _ = rollouts(model, x, [10], 3, Pictures(model.spec, ShardedDataset(ev).manifest))
    assert frames.shape == (1, 1, 3, 5, 5, 3)  # one pixel per cell
    with pytest.raises(StripsError, match="top-down raw"):  # a raw set that is no picture
        Pictures(model.spec, {"config": {}})
