"""``l2world bench gsa``: its rows follow from their timings, the FLOP counts are the documented
formulas, the goals are read off the rows, and the flags reach the settings."""

import pytest

from l2world.bench.gsa import (GSABenchConfig, bench_gsa, gsa_flops_per_token,
                               sdpa_flops_per_token)
from l2world.bench.run import run_bench
from l2world.cli import parser
from l2world.config import ConfigError

TINY = dict(d_model=16, n_heads=2, n_slots=4, chunk_size=8, seq_lens=(20, 40),
            tokens_per_batch=80, naive_tokens=40, naive_max_len=20, repeats=2)


@pytest.fixture(scope="module")
def tiny():
    return bench_gsa(GSABenchConfig(**TINY))


def test_flop_counts_are_the_documented_formulas():
    assert gsa_flops_per_token(4, 32, 32, 64) == 245_760  # D=128, H=4, M=64
    assert sdpa_flops_per_token(4, 32, 32, 1000) == 3 * 4 * 64 * 1001


def test_rows_follow_from_their_timings(tiny):
    measured = [r for r in tiny["rows"] if "seconds" in r]
    roof = {r["T"]: r["gflop_per_s"] for r in tiny["rows"] if r["variant"] == "roofline"}
    assert {r["variant"] for r in measured} >= {"chunk", "chunk-exact", "naive", "sdpa"}
    for r in measured:
        assert len(r["seconds_all"]) == 2 and r["seconds"] == pytest.approx(
            sorted(r["seconds_all"])[0] / 2 + sorted(r["seconds_all"])[1] / 2)
        assert r["tokens_per_s"] == pytest.approx(r["batch_size"] * r["T"] / r["seconds"])
        assert r["gflop_per_s"] == pytest.approx(r["flops_per_token"] * r["tokens_per_s"] / 1e9)
        assert r["roofline_fraction"] == pytest.approx(r["gflop_per_s"] / roof[r["T"]])
        want = 2 if r["variant"] in ("naive", "fla-naive") else 4  # naive_tokens 40, else 80
        assert r["batch_size"] == (want if r["T"] == 20 else want // 2)
    assert all(r["flops_per_token"] == gsa_flops_per_token(2, 8, 8, 4)
               for r in measured if r["variant"] != "sdpa")
    mm = [r for r in tiny["rows"] if r["variant"] == "roofline"]
    assert all(r["gflop_per_s"] == max(r["mm"].values()) for r in mm)


def test_naive_forms_are_skipped_past_their_length_with_the_reason(tiny):
    skipped = {r["variant"]: r["skipped"] for r in tiny["rows"] if r["T"] == 40 and "skipped" in r}
    assert "T > naive_max_len 20" in skipped["naive"]
    assert not any(r["variant"] == "naive" and r["T"] == 40 and "seconds" in r
                   for r in tiny["rows"])


def test_goals_are_read_off_the_rows():
    r = bench_gsa(GSABenchConfig(**{**TINY, "seq_lens": (1000,), "tokens_per_batch": 1000,
                                    "variants": ("chunk", "sdpa"), "repeats": 1,
                                    "d_model": 8, "n_slots": 2}))
    speed = {x["variant"]: x for x in r["rows"] if "seconds" in x}
    goals = {g["goal"]: g for g in r["goals"]}
    frac = goals["chunk roofline_fraction at T=1000 >= 0.4"]
    assert frac["value"] == speed["chunk"]["roofline_fraction"]
    ratio = goals["chunk/sdpa tokens_per_s at T=1000 >= 1"]
    assert ratio["value"] == pytest.approx(speed["chunk"]["tokens_per_s"]
                                           / speed["sdpa"]["tokens_per_s"])
    assert ratio["met"] == (ratio["value"] >= 1)


def test_cli_flags_reach_the_settings():
    args = parser().parse_args(["bench", "gsa", "--seq-len", "33", "--chunk-size", "8",
                                "--d-model", "16", "--heads", "2", "--slots", "4",
                                "--repeats", "1", "--tokens-per-batch", "66", "--threads", "1",
                                "--variants", "chunk,sdpa"])
    r = run_bench("gsa", args)
    s = r["settings"]
    assert (s["seq_lens"], s["chunk_size"], s["d_model"], s["n_heads"], s["n_slots"],
            s["repeats"], s["tokens_per_batch"], s["threads"], s["variants"], s["compile"]) == (
        (33,), 8, 16, 2, 4, 1, 66, (1,), ("chunk", "sdpa"), False)
    assert {x["variant"] for x in r["rows"]} == {"chunk", "sdpa", "roofline"}
    assert parser().parse_args(["bench", "gsa", "--device", "cuda"]).device == "cuda"


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="the CPU's skip reason")
def test_fla_kernel_is_skipped_off_cuda_with_the_reason(tiny):
    skipped = [r["skipped"] for r in tiny["rows"] if r["variant"] == "fla"]
    assert len(skipped) == 2 and all("needs a CUDA device" in r for r in skipped)


@pytest.mark.parametrize("bad", [{"seq_lens": (0,)}, {"chunk_size": 0},
                                 {"d_model": 10, "n_heads": 4}, {"variants": ("fast",)},
                                 {"device": "gpu0"}])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ConfigError, match="bench gsa"):
        GSABenchConfig(**bad)
