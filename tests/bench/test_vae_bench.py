import pytest

from l2world.bench.vae import VARIANTS, bench_vae


@pytest.mark.slow
def test_bench_vae_reports_every_variant_and_consistent_ratios():
    out = bench_vae(presets=("tiny",), batch=2, rounds=1, reps=1)
    res = out["presets"]["tiny"]
    assert (res["resolution"], res["latent_dim"], res["n_params"]) == (16, 16, 19699)
    for v in VARIANTS:
        assert all(res[v][f"{w}_images_per_s"] > 0 for w in ("encode", "decode", "train"))
    for v in list(VARIANTS)[1:]:
        for w in ("encode", "decode", "train"):
            ratio = res[v][f"{w}_images_per_s"] / res["fp32"][f"{w}_images_per_s"]
            assert res[v]["vs_fp32"][w] == pytest.approx(ratio, rel=0.01)
