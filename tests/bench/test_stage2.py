import pytest

from helpers import tiny_dataset
from l2world.bench.stage2 import bench_stage2


@pytest.mark.slow
def test_stage2_reads_the_trainers_log(tmp_path):
    data = tiny_dataset(tmp_path)
    out = bench_stage2(str(data), ("cartpole", "tiny"), steps=4, workers=(0, 1),
                       overrides=["threads=1"])
    assert out["model"] == "l2world-raw" and [r["loader_workers"] for r in out["runs"]] == [0, 1]
    for r in out["runs"]:
        assert 0 <= r["data_s"] <= r["step_s"]
        assert r["data_fraction"] == pytest.approx(r["data_s"] / r["step_s"], abs=1e-3)
    assert not list(tmp_path.glob("run*"))  # trained in a temporary directory
