"""Benchmarks report what they were asked to measure, and their derived numbers follow from
their timings (no speed thresholds: speed belongs in ``l2world bench``)."""

import statistics

import pytest
import torch

from l2world.bench.baselines import KVTransformer, cache_bytes
from l2world.bench.model import (ModelBenchConfig, _projected, bench_model, bench_train,
                                 decode_peak_rss)
from l2world.bench.run import bench_generate, run_bench
from l2world.cli import parser
from l2world.config import ConfigError

TINY = dict(d_model=16, n_heads=2, n_slots=4, n_layers=2, seq_lens=(17, 40),
            tokens_per_batch=64, repeats=2, positions=(5, 50), decode_steps=2, memory=False,
            world_models=())


@pytest.fixture(scope="module")
def tiny_model_bench():
    return bench_model(ModelBenchConfig(**TINY))


def test_bench_model_says_which_chunk_backend_ran(tiny_model_bench):
    assert tiny_model_bench["settings"]["device"] == "cpu"
    assert tiny_model_bench["chunk_backend"] == "ours"  # fla's kernel only on CUDA


def test_bench_model_train_rows_ratios_and_medians(tiny_model_bench):
    rows, ratios = tiny_model_bench["train"], tiny_model_bench["train_ratios"]
    measured = [r for r in rows if "skipped" not in r]
    variants = {"chunk", "naive", "fla-naive", "softmax"}
    fla_missing = [r for r in rows if r["variant"] == "fla-naive" and r["T"] is None]
    if fla_missing:
        variants.discard("fla-naive")
        assert "not installed" in fla_missing[0]["skipped"]
    assert {(r["T"], r["variant"], r["threads"]) for r in measured} == {
        (T, v, th) for T in (17, 40) for v in variants for th in (1, 2)}
    for r in measured:
        assert r["batch_size"] == max(1, 64 // r["T"]) and len(r["seconds_all"]) == 2
        assert r["seconds"] == statistics.median(r["seconds_all"])
        assert r["tokens_per_s"] == pytest.approx(r["batch_size"] * r["T"] / r["seconds"])
    speed = {(r["T"], r["variant"], r["threads"]): r["tokens_per_s"] for r in measured}
    assert len(ratios) == 2 * 2 * (len(variants) - 1)
    for q in ratios:
        num, den = q["ratio"].split("/")
        assert q["value"] == pytest.approx(speed[q["T"], num, q["threads"]]
                                           / speed[q["T"], den, q["threads"]])


@pytest.mark.slow
def test_bench_model_skips_variants_projected_past_the_budget_with_a_reason():
    cfg = ModelBenchConfig(**{**TINY, "max_seconds": 1e-9})
    rows, ratios = bench_train(cfg)
    at_40 = [r for r in rows if r["T"] == 40]
    assert at_40 and all("projected" in r["skipped"] and "T=17" in r["skipped"] for r in at_40)
    assert all(q["T"] == 17 for q in ratios)


def test_projection_scales_time_per_token_by_the_growth_of_the_last_two_points():
    assert _projected([], 100, 100) is None
    assert _projected([(10, 40, 1.0)], 20, 40)[0] == pytest.approx(2.0)  # one point: ~T^1
    assert _projected([(10, 40, 1.0), (20, 40, 1.0)], 40, 80)[0] == pytest.approx(2.0)  # T^0
    seconds, why = _projected([(10, 40, 1.0), (20, 40, 8.0)], 40, 40)  # ~T^3, clamped to T^2
    assert seconds == pytest.approx(32.0) and "T^2.0" in why


def test_bench_model_inference_state_is_flat_and_kv_cache_grows(tiny_model_bench):
    result = tiny_model_bench
    rows = result["inference"]
    nbytes = {(r["model"], r["position"]): r["state_bytes"] for r in rows}
    L, D, H, M = 2, 16, 2, 4
    assert nbytes["gsa", 5] == nbytes["gsa", 50] == L * H * 2 * (D // H) * M * 4
    assert nbytes["kv-transformer", 50] == 2 * L * 50 * D * 4
    assert all(len(r["ms_per_step_all"]) == 2 for r in rows)
    assert {(r["model"], r["position"], r["threads"]) for r in rows} == {
        (m, P, th) for m in ("gsa", "kv-transformer") for P in (5, 50) for th in (1, 2)}
    ms = {(r["model"], r["position"], r["threads"]): r["ms_per_step"] for r in result["inference"]}
    for q in result["inference_ratios"]:
        assert q["value"] == pytest.approx(ms[q["model"], 50, q["threads"]]
                                           / ms[q["model"], 5, q["threads"]])
    assert len(result["inference_ratios"]) == 4
    assert result["settings"] == {**TINY, "threads": (1, 2), "max_seconds": 30.0, "chunk_size": 16,
                                  "device": "cpu"}
    assert result["memory"] == []


@pytest.mark.slow
def test_kv_cache_steps_equal_the_full_causal_forward():
    """The baseline is a real transformer: decoding from a prefilled cache gives the outputs of
    one causal pass over the whole sequence."""
    torch.manual_seed(0)
    model = KVTransformer(16, 2, 2).eval()
    x = torch.randn(2, 12, 16)
    with torch.no_grad():
        full, _ = model.prefill(x, capacity=12)
        y, cache = model.prefill(x[:, :7], capacity=12)
        steps = [model.step(x[:, t], cache) for t in range(7, 12)]
    torch.testing.assert_close(y, full[:, :7])
    torch.testing.assert_close(torch.stack(steps, 1), full[:, 7:], atol=1e-5, rtol=1e-5)
    assert cache_bytes(cache) == 2 * 2 * 2 * 12 * 16 * 4


def test_decode_peak_rss_reports_state_bytes_and_a_peak_at_least_the_start():
    fields = {**TINY, "seq_lens": list(TINY["seq_lens"]), "positions": [5, 50]}
    r = decode_peak_rss(fields, "kv-transformer", 50)
    if "skipped" in r:
        pytest.skip(r["skipped"])
    assert r["state_bytes"] == 2 * 2 * 50 * 16 * 4
    assert r["peak_rss_decode_mib"] >= r["rss_before_decode_mib"] > 0


@pytest.mark.parametrize("bad", [{"seq_lens": ()}, {"threads": (0,)}, {"max_seconds": 0},
                                 {"d_model": 10, "n_heads": 4}, {"device": "gpu0"}])
def test_bench_model_refuses_bad_settings(bad):
    with pytest.raises(ConfigError, match="bench model"):
        ModelBenchConfig(**bad)


def test_bench_generate_counts_steps():
    r = bench_generate("4-envs", scale=1 / 4000, workers=1)
    assert r["steps"] == 4 * 8 * 200 and r["bytes"] > 4 * 8 * 200 * 4  # at least the obs
    assert r["steps_per_s"] == pytest.approx(r["steps"] / r["seconds"], rel=0.2, abs=1)


@pytest.mark.slow
def test_bench_maze_generate_counts_frames():
    from l2world.bench.run import bench_maze_generate
    r = bench_maze_generate("cpu-few-s", scale=0.01, workers=1)
    assert r["resolution"] == 32 and r["bytes"] > r["frames"] * 32 * 32 * 3 // 10
    assert r["frames_per_s"] == pytest.approx(r["frames"] / r["seconds"], rel=0.2, abs=1)
