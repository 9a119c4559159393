import numpy as np
import pytest
import torch

from helpers import tiny_config, tiny_dataset
from l2world.data.format import ShardedDataset
from l2world.eval.aggregate import error_vs_context, log_bins, mean_ci
from l2world.eval.bme import best_matching_error
from l2world.eval.evaluate import evaluate, stream_errors
from l2world.runs import load_run
from l2world.eval.results import read_results
from l2world.report.report import report
from l2world.train.trainer import train


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("e")
    train_data = tiny_dataset(root)
    seen = tiny_dataset(root, "eval-seen-4envs", scale=1 / 64)  # 4 per env
    unseen = tiny_dataset(root, "eval-scope2", scale=1 / 4)  # 256 envs, 1 each
    run = train(tiny_config(max_steps=3), train_data, root / "runs" / "tiny4", progress=False)
    return root, run, seen, unseen


@pytest.fixture(scope="module")
def evaluated(setup):
    """The results directory of ``setup``'s run on both evaluation sets (every test that reads
    results uses this, so none depends on another test having run first)."""
    root, run, seen, unseen = setup
    res_dir = root / "results"
    for ds in (seen, unseen):
        evaluate(run, ds, res_dir, batch_size=64, progress=False)
    return res_dir


@pytest.mark.slow
def test_rows_cover_every_valid_position_and_mark_seen(setup, evaluated):
    root, run, seen, unseen = setup
    res_dir = evaluated
    res = read_results(sorted(res_dir.glob("*.parquet")))
    for ds_path, flag in ((seen, 1), (unseen, 0)):
        ds = ShardedDataset(ds_path)
        name = ds.manifest["name"]
        rows = (res["dataset"] == name) & (res["metric"] == "mse") & (res["k"] == 1)
        term = ds.column("terminated")[:, :-1]
        assert rows.sum() == (~term).sum()
        for k in (2, 4, 8):  # forked rollouts at T = 1, 10, 100 (1000, 10000 do not fit)
            kr = (res["dataset"] == name) & (res["metric"] == "mse") & (res["k"] == k)
            assert set(res["t"][kr].tolist()) == {1, 10, 100}
            for T in (1, 10, 100):
                valid = ~term[:, T - 1:T + k - 1].any(1)
                assert np.array_equal(np.sort(res["trajectory"][kr & (res["t"] == T)]),
                                      np.nonzero(valid)[0])
        assert (res["seen"][rows] == flag).all()
        t = res["t"][rows]
        assert t.min() == 1 and t.max() == 199
        assert np.isfinite(res["value"][rows]).all() and (res["value"][rows] >= 0).all()
        b = (res["dataset"] == name) & (res["metric"] == "bme")
        assert b.sum() == ds.manifest["config"]["n_envs"]
    bme_seen = res["value"][(res["dataset"] == "eval-seen-4envs") & (res["metric"] == "bme")]
    assert bme_seen.max() < 1e-8  # the true simulator is among the training envs
    bme_unseen = res["value"][(res["dataset"] == "eval-scope2") & (res["metric"] == "bme")]
    assert bme_unseen.min() > 1e-6


def test_recurrent_errors_equal_chunk_forward(setup):
    _, run, seen, _ = setup
    model, _ = load_run(run)
    ds = ShardedDataset(seen)
    w = [ds.window(i) for i in range(3)]
    obs, act, rst, term = (np.stack([x[k] for x in w]) for k in
                           ("obs", "action", "reset", "terminated"))
    x = {k: torch.from_numpy(v) for k, v in
         (("obs", obs), ("action", act), ("reset", rst), ("terminated", term))}
    err = stream_errors(model, x)["mse"]
    with torch.no_grad():
        pred, _ = model(*map(torch.from_numpy, (obs, act, rst)))
    ref = ((pred[:, :-1] - model.normalise(torch.from_numpy(obs[:, 1:]))) ** 2).mean(-1).numpy()
    ok = ~term[:, :-1]
    np.testing.assert_allclose(err[ok], ref[ok], rtol=1e-4, atol=1e-7)
    assert np.isnan(err[~ok]).all()


def test_bme_picks_the_true_env():
    rng = np.random.default_rng(0)
    from l2world.data.cartpole import rollout
    from l2world.envs.cartpole.scopes import sample_params
    params = sample_params("scope12", 5, rng)
    data = rollout(params, np.full(5, 0.5), rng, traj_len=60)
    envs, bme, best = best_matching_error(data["obs"], data["action"], data["terminated"],
                                          np.arange(5), params[::-1].copy())
    assert np.array_equal(best, np.arange(5)[::-1]) and bme.max() < 1e-8


def test_aggregation_bins_and_ci():
    edges = log_bins(199)
    assert edges[0] == 1 and edges[-1] == 200 and np.all(np.diff(edges) > 0)
    mu, half = mean_ci(np.array([1.0, 2.0, 3.0]))
    assert mu == 2.0 and half == pytest.approx(4.303 * 1 / np.sqrt(3), rel=1e-3)
    res = {"model": np.array(["m"] * 4, dtype=object), "train_set": np.array(["s"] * 4, dtype=object),
           "dataset": np.array(["d"] * 4, dtype=object), "metric": np.array(["mse"] * 4, dtype=object),
           "env_id": np.array([1, 1, 1, 2]), "seen": np.zeros(4), "trajectory": np.arange(4),
           "t": np.array([1, 1, 1, 1]), "value": np.array([1.0, 3.0, 2.0, 10.0])}
    (c,) = error_vs_context(res)
    assert c["mean"][0] == pytest.approx(6.0)  # mean of env means (2, 10), not of rows (4)
    assert c["n_envs"][0] == 2


@pytest.mark.slow
def test_report_from_results_only(setup, evaluated):
    root, *_ = setup
    out = report([root / "results"], root / "report")
    text = out.read_text()
    for png in ("error_vs_context.png", "bme.png"):
        assert (root / "report" / png).stat().st_size > 10_000
    # every cell of the T-bin table is the mean over envs of each env's mean one-step error
    from l2world.eval.results import result_files
    res = read_results(result_files([root / "results"]))
    lines = text.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("| dataset | training set"))
    cols = [c.strip() for c in lines[head].strip("|").split("|")]
    body = []
    for line in lines[head + 2:]:
        if not line.startswith("| "):
            break  # the first table ends here
        body.append(line)
    rows = [dict(zip(cols, (c.strip() for c in line.strip("|").split("|")))) for line in body]
    assert {r["dataset"] for r in rows} == {"eval-seen-4envs", "eval-scope2"}
    bins = {"T=1": (1, 1), "T=2-10": (2, 10), "T=11-100": (11, 100), "T>=101": (101, 10**9)}
    checked = 0
    for r in rows:
        for col, (lo, hi) in bins.items():
            if not r.get(col):
                continue
            sel = ((res["dataset"] == r["dataset"]) & (res["metric"] == "mse") & (res["k"] == 1)
                   & (res["t"] >= lo) & (res["t"] <= hi))
            envs = np.unique(res["env_id"][sel])
            want = np.mean([res["value"][sel & (res["env_id"] == e)].mean() for e in envs])
            assert float(r[col].split(" ± ")[0]) == pytest.approx(want, rel=5e-3), (r, col)
            checked += 1
    assert checked == 8


def test_bme_screening_finds_the_exhaustive_minimum():
    rng = np.random.default_rng(1)
    from l2world.data.cartpole import rollout
    from l2world.envs.cartpole.scopes import sample_params
    evals = sample_params("scope2", 6, rng)
    data = rollout(evals, np.full(6, 0.5), rng, traj_len=100)
    train_params = sample_params("scope12", 300, rng)
    args = (data["obs"], data["action"], data["terminated"], np.arange(6), train_params)
    _, fast, best_fast = best_matching_error(*args, candidates=16)
    _, exact, best_exact = best_matching_error(*args, candidates=10**6)
    assert np.array_equal(best_fast, best_exact)
    np.testing.assert_array_equal(fast, exact)


def test_report_on_another_metric_with_t0(tmp_path):
    """The theory lab's results (metric tv, positions from t = 0, several models per training
    set) go through the same report: the metric is picked, t = 0 has its own bin and column."""
    from l2world.errors import L2WorldError
    from l2world.eval.results import write_rows

    rng = np.random.default_rng(0)
    f = tmp_path / "r.csv.gz"
    first = True
    for model, scale in (("gsa-E4", 1.0), ("EL-bayes", 0.5)):
        for env in range(3):
            t = np.arange(40)
            write_rows(f, model, "E=4;S=4", "mode-unseen", np.full(40, f"e{env}"),
                       np.zeros(40, bool), np.zeros(40, int), t, "tv",
                       scale / (1 + t) + 0.01 * rng.random(40), mode="wt" if first else "at")
            first = False
    res = read_results([f])
    curves = error_vs_context(res, metric="tv")
    assert len(curves) == 2 and all(c["T"][0] == 0.5 for c in curves)
    c = next(c for c in curves if c["model"] == "EL-bayes")
    assert c["mean"][0] == pytest.approx(0.5, abs=0.02)      # the t = 0 bin holds t = 0 only
    md = report([f], tmp_path / "rep").read_text()
    assert "T=0 |" in md and "EL-bayes" in md and "BME" not in md
    assert (tmp_path / "rep" / "error_vs_context.png").is_file()
    with pytest.raises(L2WorldError, match="metric 'mse' is not in the results; present: tv"):
        report([f], tmp_path / "rep2", metric="mse")


@pytest.mark.slow
def test_checkpoints_and_seeds_of_one_run_are_kept_apart(setup, tmp_path):
    """An early and the final checkpoint (and another eval seed) get their own results files
    and their own rows in the report; the eval config is saved beside each."""
    import json
    root, run, seen, _ = setup
    ckpt = torch.load(run / "ckpt.pt", weights_only=False)
    ckpt["step"] = 1
    torch.save(ckpt, tmp_path / "early.pt")
    out = tmp_path / "res"
    paths = [evaluate(run, seen, out, progress=False, horizons=(1, 2)),
             evaluate(run, seen, out, progress=False, checkpoint=tmp_path / "early.pt",
                      horizons=(1, 2)),
             evaluate(run, seen, out, progress=False, seed=3, horizons=(1, 2))]
    assert [p.name for p in paths] == [f"tiny4__eval-seen-4envs__step{s:07d}__seed{e}.parquet"
                                       for s, e in ((3, 0), (1, 0), (3, 3))]
    cfg = json.loads(paths[1].with_suffix(".json").read_text())
    assert cfg["config"]["horizons"] == [1, 2] and cfg["checkpoint"]["step"] == 1
    res = read_results(paths)
    assert set(res["model"].tolist()) == {"tiny4@3/seed0", "tiny4@1/seed0", "tiny4@3/seed3"}
    md = report([out], tmp_path / "rep").read_text()
    assert "| tiny4@1/seed0 |" in md and "| tiny4@3/seed0 |" in md
    assert read_results(paths[:1])["model"][0] == "tiny4"  # one checkpoint: the run's name


def test_old_csv_results_are_still_read(tmp_path):
    from l2world.eval.results import write_rows
    f = tmp_path / "old.csv.gz"
    write_rows(f, "m", "s", "d", np.array([4, 4, 5]), np.ones(3, bool), np.arange(3),
               np.array([1, 2, -1]), "mse", np.array([1.0, 2.0, 3.0]))
    res = read_results([f])
    assert res["k"].tolist() == [1, 1, -1] and res["step"].tolist() == [-1] * 3
    assert res["env_id"].tolist() == ["4", "4", "5"]
