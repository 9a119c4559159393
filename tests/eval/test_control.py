import numpy as np
import pytest
from scipy import stats

from l2world.eval.control import horizon_control, restart_windows
from l2world.eval.results import ResultsError, read_results, write_rows


def _rows(model, dataset, env, traj, t, metric, value):
    n = len(value)
    col = lambda v: np.array([v] * n, dtype=object)  # noqa: E731
    return {"model": col(model), "train_set": col("train"), "dataset": col(dataset),
            "env_id": np.asarray(env, dtype=object), "seen": np.zeros(n, int),
            "trajectory": np.asarray(traj), "t": np.asarray(t), "metric": col(metric),
            "value": np.asarray(value, float)}


def _cat(*parts):
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _synthetic(rng, gains, model="m", dataset="d", shuffle=True):
    """Env e has trajectories 2e, 2e+1 (env 0 has a third, 99); full = restarted + gain[e] +
    noise at t = 101..200, restarted rows only at every 10th t."""
    parts = []
    for e, gain in enumerate(gains):
        trajs = [2 * e, 2 * e + 1] + ([99] if e == 0 else [])
        for j in trajs:
            t = np.arange(101, 201)
            full = rng.normal(20, 1, len(t))
            parts.append(_rows(model, dataset, [f"env{e}"] * len(t), [j] * len(t), t, "psnr", full))
            sel = t % 10 == 1
            rest = full[sel] - gain - rng.normal(0, 0.1, sel.sum())
            parts.append(_rows(model, dataset, [f"env{e}"] * sel.sum(), [j] * sel.sum(), t[sel],
                               "psnr@w100", rest))
    res = _cat(*parts)
    if shuffle:
        order = rng.permutation(len(res["value"]))
        res = {k: v[order] for k, v in res.items()}
    return res


def _by_hand(res, w):
    """Per-env mean of the paired difference, then mean and t-interval over envs (loops)."""
    full = {(j, t): v for j, t, m, v in zip(res["trajectory"], res["t"], res["metric"],
                                            res["value"]) if m == "psnr"}
    per_env = {}
    for e, j, t, m, v in zip(res["env_id"], res["trajectory"], res["t"], res["metric"],
                             res["value"]):
        if m == f"psnr@w{w}":
            per_env.setdefault(e, []).append(full[(j, t)] - v)
    d = np.array([np.mean(v) for v in per_env.values()])
    half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
    return d.mean(), half, len(d)


def test_matches_a_by_hand_paired_per_env_computation():
    rng = np.random.default_rng(0)
    res = _synthetic(rng, gains=[0.5, 1.0, 2.0, 1.5])
    (row,) = horizon_control(res)
    mean, half, n = _by_hand(res, 100)
    assert row["w"] == 100 and row["n_envs"] == n == 4
    assert row["mean"] == pytest.approx(mean) and row["ci"] == pytest.approx(half)
    assert row["n_pairs"] == 9 * 10  # 9 trajectories x 10 restarted positions
    # envs are weighted equally: env 0's extra trajectory does not pull the mean to 0.5
    assert row["mean"] == pytest.approx(np.mean([0.5, 1.0, 2.0, 1.5]), abs=0.05)


def test_pairs_by_trajectory_and_t_not_by_row_order():
    a = horizon_control(_synthetic(np.random.default_rng(1), [1, 2, 3], shuffle=False))
    b = horizon_control(_synthetic(np.random.default_rng(1), [1, 2, 3], shuffle=True))
    assert a[0]["mean"] == pytest.approx(b[0]["mean"])
    # full and restarted are the env-averaged metric on the paired positions only
    (row,) = horizon_control(_synthetic(np.random.default_rng(2), [1, 1]))
    assert row["full"] - row["restarted"] == pytest.approx(row["mean"])


def test_no_gain_gives_a_ci_that_covers_zero_and_a_gain_one_that_excludes_it():
    rng = np.random.default_rng(2)
    (flat,) = horizon_control(_synthetic(rng, gains=rng.normal(0, 0.2, 12)))
    assert abs(flat["mean"]) < flat["ci"]
    (win,) = horizon_control(_synthetic(rng, gains=rng.normal(1.5, 0.2, 12)))
    assert win["mean"] - win["ci"] > 1.0


def test_one_row_per_model_dataset_and_window():
    rng = np.random.default_rng(3)
    parts = [_synthetic(rng, [1, 2], model=m, dataset=d) for m in ("a", "b") for d in ("u", "s")]
    w10 = _synthetic(rng, [0.1, 0.2], model="a", dataset="u")
    w10["metric"] = np.where(w10["metric"] == "psnr@w100", "psnr@w10", w10["metric"])
    w10["metric"] = w10["metric"].astype(object)
    w10 = {k: v[w10["metric"] == "psnr@w10"] for k, v in w10.items()}
    res = _cat(*parts, w10)  # w10 rows lie on the (a, u) full rows' trajectory and t grid
    assert restart_windows(res) == [10, 100]
    rows = horizon_control(res)
    keys = [(r["model"], r["dataset"], r["w"]) for r in rows]
    assert sorted(keys) == sorted([("a", "u", 10)] + [(m, d, 100) for m in "ab" for d in "us"])
    assert horizon_control(res, windows=[100])[0]["w"] == 100


def test_missing_window_or_unpaired_rows_are_refused():
    rng = np.random.default_rng(4)
    res = _synthetic(rng, [1, 2])
    with pytest.raises(ResultsError, match="psnr@w10 .*--restart 10"):
        horizon_control(res, windows=[10])
    with pytest.raises(ResultsError, match="no latent_mse@w100"):
        horizon_control(res, metric="latent_mse", windows=[100])
    orphan = _cat(res, _rows("m", "d", ["env0"], [0], [5000], "psnr@w100", [1.0]))
    with pytest.raises(ResultsError, match="trajectory 0, t 5000"):
        horizon_control(orphan)


def test_reads_long_form_results_files(tmp_path):
    rng = np.random.default_rng(5)
    res = _synthetic(rng, [1.0, 2.0, 3.0], shuffle=False)
    path = tmp_path / "r.csv.gz"
    for i, metric in enumerate(("psnr", "psnr@w100")):
        m = res["metric"] == metric
        write_rows(path, "m", "train", "d", res["env_id"][m], res["seen"][m],
                   res["trajectory"][m], res["t"][m], metric, res["value"][m],
                   "wt" if i == 0 else "at")
    (row,) = horizon_control(read_results([path]))
    assert row["mean"] == pytest.approx(horizon_control(res)[0]["mean"], rel=1e-4)
