from l2world.bench.gsa import bench_gsa
from l2world.bench.run import bench_generate


def test_bench_gsa_reports_positive_throughput():
    r = bench_gsa(batch_size=2, seq_len=33, d_model=16, n_layers=1, n_heads=2, n_slots=4,
                  repeats=1)
    assert r["train_chunk_tokens_per_s"] > 0 and r["step_tokens_per_s"] > 0
    assert r["train_naive_tokens_per_s"] > 0


def test_bench_generate_counts_steps():
    r = bench_generate("4-envs", scale=1 / 4000, workers=1)
    assert r["steps"] == 4 * 8 * 200 and r["steps_per_s"] > 0 and r["bytes"] > 0


def test_bench_maze_generate_counts_frames():
    from l2world.bench.run import bench_maze_generate
    r = bench_maze_generate("cpu-few-s", scale=0.01, workers=1)
    assert r["frames"] > 0 and r["frames_per_s"] > 0 and r["resolution"] == 32
