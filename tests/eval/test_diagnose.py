"""``l2world diagnose``: each diagnostic against what it must give on known cases (no change
gives exactly no loss, a model that reads only its last frames shows no horizon effect beyond
them, the forked predictive-coding run equals re-running the prefix), the report's sections,
the CLI and bad input."""

import json

import numpy as np
import pytest
import torch

import l2world.eval.diagnose.common
import l2world.eval.evaluate
from helpers import tiny_config, tiny_dataset
from l2world.cli import main
from l2world.eval.bme import best_matching_error
from l2world.eval.diagnose.checkpoints import (CheckpointsConfig, diagnose_checkpoints,
                                               run_checkpoints)
from l2world.eval.diagnose.common import DiagnoseError, env_summary, open_eval
from l2world.eval.diagnose.horizon import HorizonConfig, diagnose_horizon
from l2world.eval.diagnose.memory import (MemoryConfig, default_layers, diagnose_memory, embed,
                                          pick_trajectories)
from l2world.eval.diagnose.predictive import (PredictiveConfig, correlation, diagnose_predictive,
                                              naive_replaced, replaced_errors)
from l2world.eval.diagnose.shuffle import (ShuffleConfig, context_permutation, diagnose_shuffle,
                                           shuffle_context, window_ends, windows)
from l2world.eval.evaluate import evaluate
from l2world.eval.results import read_results
from l2world.models.base import ModelError, WorldModel, copy_state
from l2world.report.report import report
from l2world.data.batches import gather
from l2world.train.trainer import train


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("diag")
    data = tiny_dataset(root)
    seen = tiny_dataset(root, "eval-seen-4envs", scale=1 / 64)  # 4 envs, 4 trajectories each
    unseen = tiny_dataset(root, "eval-scope2", scale=1 / 32)  # 256 envs, 1 each
    run = train(tiny_config(max_steps=6, ckpt_every=6, keep_every=2, n_layers=3), data,
                root / "runs" / "tiny4", progress=False)
    return {"root": root, "run": run, "seen": seen, "unseen": unseen}


def _read(path):
    return json.loads(path.read_text())


# ------------------------------------------------------------------------------------- shuffle

def test_context_permutation_moves_exactly_the_drawn_positions_and_never_o_T():
    rng = np.random.default_rng(0)
    perm = context_permutation(50, 21, 0.5, rng)
    assert perm.shape == (50, 21)
    for row in perm:
        assert sorted(row) == list(range(21))  # a permutation
        assert row[-1] == 20  # o_T stays
        assert (row != np.arange(21)).sum() == 10  # round(0.5 * 20) moved, none in place
    assert (context_permutation(5, 21, 0.0, rng) == np.arange(21)).all()
    assert (context_permutation(5, 2, 1.0, rng) == np.arange(2)).all()  # one slot: no move


def test_shuffle_context_moves_observations_and_keeps_actions_in_place():
    x = {"obs": torch.arange(2 * 6 * 3.).view(2, 6, 3), "action": torch.arange(12).view(2, 6)}
    perm = np.array([[1, 0, 2, 3, 4], [0, 2, 1, 3, 4]])
    xs = shuffle_context(x, ["obs"], perm)
    assert torch.equal(xs["action"], x["action"][:, :5])
    assert torch.equal(xs["obs"][0, 0], x["obs"][0, 1]) and torch.equal(xs["obs"][1, 2],
                                                                        x["obs"][1, 1])
    assert torch.equal(xs["obs"][:, 3:], x["obs"][:, 3:5])


def test_shuffle_windows_cut_the_context_and_target_of_every_scored_position():
    ends = window_ends(10, 200, 8)
    assert ends[0] == 9 and ends[-1] == 198 and len(ends) == 8  # the prefix ... the last target
    assert window_ends(10, 12, 8).tolist() == [9, 10]  # no repeats
    x = {"obs": torch.arange(2 * 30 * 3.).view(2, 30, 3), "action": torch.arange(60).view(2, 30)}
    xw = windows(x, 4, np.array([3, 20]))
    assert xw["obs"].shape == (4, 5, 3) and xw["action"].shape == (4, 5)
    assert torch.equal(xw["obs"][3], x["obs"][1, 17:22])  # trajectory 1, end 20: steps 17..21
    assert torch.equal(xw["action"][0], x["action"][0, :5])


def test_shuffle_scores_many_windows_and_the_first_is_the_prefix(setup, tmp_path):
    cfg = ShuffleConfig(fractions=(0.5,), contexts=(10,), batch_size=8)
    r = _read(diagnose_shuffle(setup["run"], setup["seen"], tmp_path, cfg))
    (row,) = r["rows"]
    n = row["intact"]["seen"]["n"]  # a window whose target ends an episode has no score
    assert len(row["positions"]) == 8 and 7 * r["n_trajectories"] < n <= 8 * r["n_trajectories"]
    one = ShuffleConfig(fractions=(0.5,), contexts=(10,), batch_size=8, positions=1)
    r1 = _read(diagnose_shuffle(setup["run"], setup["seen"], tmp_path / "one", one))
    res = read_results([evaluate(setup["run"], setup["seen"], tmp_path / "ev", progress=False,
                                 contexts=(10,), horizons=(1,))])
    at_10 = (res["metric"] == "mse") & (res["t"] == 10)  # the stream's prediction of o_11
    _, means = np.unique(res["env_id"][at_10], return_inverse=True)
    stream = np.bincount(means, res["value"][at_10]) / np.bincount(means)
    assert r1["rows"][0]["intact"]["seen"]["mean"] == pytest.approx(stream.mean(), rel=1e-5)


@pytest.mark.slow
def test_shuffle_nothing_loses_exactly_nothing_and_half_loses_something(setup, tmp_path):
    cfg = ShuffleConfig(fractions=(0.0, 0.5), contexts=(10, 100, 5000), batch_size=8)
    r = _read(diagnose_shuffle(setup["run"], setup["seen"], tmp_path, cfg))
    assert r["metric"] == "mse" and r["dataset"] == "eval-seen-4envs" and r["step"] == 6
    assert {row["T"] for row in r["rows"]} == {10, 100}  # 5000 does not fit 200 steps
    for row in r["rows"]:
        s = row["loss"]["seen"]
        assert "unseen" not in row["loss"] and s["n_envs"] == 4
        if row["fraction"] == 0:
            assert s["mean"] == 0 and s["ci"] == 0 and row["moved"] == 0
            assert row["intact"]["seen"]["mean"] == row["shuffled"]["seen"]["mean"]
        else:
            assert s["mean"] != 0 and row["moved"] == round(0.5 * (row["T"] - 1))


def test_env_summary_averages_each_env_first_then_a_t_interval():
    env = np.array([0, 0, 0, 1, 2, 3])
    value = np.array([1.0, 1.0, 4.0, 3.0, np.nan, 5.0])
    s = env_summary(env, np.zeros(6, bool), value)["unseen"]
    means = np.array([2.0, 3.0, 5.0])  # env 2 has no finite value
    half = 4.302652729749464 * means.std(ddof=1) / np.sqrt(3)  # t_{0.975, 2}
    assert s["n_envs"] == 3 and s["mean"] == pytest.approx(10 / 3)
    assert s["ci"] == pytest.approx(half)


# ------------------------------------------------------------------------------------- horizon

class LastFrames(WorldModel):
    """A model that reads only its last ``n`` inputs: each step re-runs ``inner`` from a fresh
    state on them (the 4-frame-stack world models' kind of context)."""

    name = "last-frames"

    def __init__(self, inner: WorldModel, n: int = 4):
        super().__init__(inner.cfg, inner.spec)
        self.inner, self.n = inner, n

    def eval_keys(self, spec):
        return self.inner.eval_keys(spec)

    def step(self, x, state=None):
        state = ([] if state is None else list(state))[-(self.n - 1):] + [x]
        s = None
        for xi in state:
            pred, s = self.inner.step(xi, s)
        return pred, state

    def errors(self, pred, x, x_next):
        return self.inner.errors(pred, x, x_next)


def test_horizon_restart_covering_the_whole_context_loses_nothing(setup, tmp_path):
    # one scored position, t = w: the restarted context o_1..o_w is the whole context
    cfg = HorizonConfig(windows=(50,), t_min=50, stride=1000)
    r = _read(diagnose_horizon(setup["run"], setup["seen"], tmp_path, cfg))
    (row,) = r["rows"]
    assert row["w"] == 50 and row["split"] == "seen" and row["n_pairs"] > 0
    assert abs(row["loss"]) < 1e-9 and row["full"] == pytest.approx(row["restarted"])


@pytest.mark.slow
def test_horizon_of_a_last_4_frames_model_is_flat_beyond_4(setup, tmp_path, monkeypatch):
    from l2world.runs import load_run

    def patched(run, checkpoint=None, device="cpu"):
        model, meta = load_run(run, checkpoint, device)
        return LastFrames(model).eval(), meta
    monkeypatch.setattr(l2world.eval.evaluate, "load_run", patched)
    monkeypatch.setattr(l2world.eval.diagnose.common, "load_run", patched)
    cfg = HorizonConfig(windows=(1, 2, 4, 10, 100, 1000), stride=25)
    r = _read(diagnose_horizon(setup["run"], setup["seen"], tmp_path, cfg))
    assert r["windows"] == [1, 2, 4, 10, 100] and r["skipped_windows"] == [1000]
    assert r["config"]["t_min"] == 100
    loss = {row["w"]: row["loss"] for row in r["rows"]}
    for w in (4, 10, 100):
        assert abs(loss[w]) < 1e-6
    assert loss[1] > 100 * max(abs(loss[w]) for w in (4, 10, 100))
    assert abs(loss[2]) > 1e-6
    # the real model, unlike it, gains from context beyond 4 frames (at least a little)
    monkeypatch.undo()
    real = _read(diagnose_horizon(setup["run"], setup["seen"], tmp_path / "real",
                                  HorizonConfig(windows=(10,), stride=25)))
    assert abs(real["rows"][0]["loss"]) > 1e-9


# ----------------------------------------------------------------------- predictive coding

def test_predictive_fork_equals_rerunning_every_prefix(setup):
    o = open_eval(setup["run"], setup["seen"])
    x = o.batch(np.arange(6), 40)
    stream, repl = replaced_errors(o.model, x, (2, 10, 30, 33, 35), 5)
    assert sorted(repl) == [2, 10, 30, 33, 35]
    for T in (2, 10, 35):
        naive = naive_replaced(o.model, x, T, 5)
        np.testing.assert_allclose(repl[T]["mse"], naive["mse"], rtol=1e-5, atol=1e-7)
    assert stream["mse"].shape == (6, 39)


def test_predictive_coding_with_a_perfect_prediction_loses_nothing(setup, tmp_path,
                                                                   monkeypatch):
    # a replacement by the true frame (as_input ignores the prediction) must change nothing
    from l2world.models.world_model import RawWorldModel
    monkeypatch.setattr(RawWorldModel, "as_input", lambda self, pred, x: x)
    cfg = PredictiveConfig(contexts=(10, 100, 195), k_max=8, sequences=20, batch_size=8)
    r = _read(diagnose_predictive(setup["run"], setup["unseen"], tmp_path, cfg))
    assert [row["T"] for row in r["rows"]] == [10, 100]  # 195 + 8 > 200
    for row in r["rows"]:
        d = np.array(row["delta"], dtype=float)
        assert d.shape == (8, 20)
        assert np.nanmax(np.abs(d)) == 0


def test_predictive_coding_loss_follows_the_replaced_frames_error(setup, tmp_path):
    cfg = PredictiveConfig(contexts=(10, 100), k_max=8, sequences=32, batch_size=16)
    r = _read(diagnose_predictive(setup["run"], setup["unseen"], tmp_path, cfg))
    assert r["error_metric"] == "mse" and r["n_sequences"] == 32 and r["k"] == list(range(1, 9))
    row = r["rows"][0]
    e, d1 = (np.array(v, dtype=float) for v in (row["replaced_error"], row["delta"][0]))
    assert np.isfinite(e).sum() > 20
    c = row["correlation"][0]
    ok = np.isfinite(e) & np.isfinite(d1)
    assert c["n"] == ok.sum() and c["pearson"] == pytest.approx(np.corrcoef(e[ok], d1[ok])[0, 1])
    assert row["summary"][0]["unseen"]["n_envs"] == ok.sum()


def test_correlation_of_too_few_or_constant_pairs_is_undefined():
    assert correlation(np.ones(5), np.arange(5.0))["pearson"] is None
    assert correlation(np.arange(2.0), np.arange(2.0))["pearson"] is None
    assert correlation(np.arange(5.0), 2 * np.arange(5.0))["pearson"] == pytest.approx(1)


def test_predictive_coding_refuses_T_below_2():
    with pytest.raises(DiagnoseError, match=">= 2"):
        PredictiveConfig(contexts=(1, 10))


# ----------------------------------------------------------------------------- memory map

def test_default_layers_are_the_papers():
    assert default_layers(18) == [1, 6, 12, 18]
    assert default_layers(3) == [1, 2, 3] and default_layers(1) == [1]


def test_memory_features_are_the_gsa_state_of_every_layer(setup):
    o = open_eval(setup["run"], setup["seen"])
    x = o.batch(np.arange(3), 5)
    state = None
    for t in range(5):
        _, state = o.model.step({k: v[:, t] for k, v in x.items()}, state)
    feats = o.model.memory_features(state)
    assert sorted(feats) == [1, 2, 3]
    hk, hv = state[1]
    assert torch.equal(feats[2], torch.cat([hk.flatten(1), hv.flatten(1)], 1))


def test_a_model_without_memory_is_refused_by_name(setup, tmp_path, monkeypatch):
    from l2world.runs import load_run

    def patched(run, checkpoint=None, device="cpu"):
        model, meta = load_run(run, checkpoint, device)
        return LastFrames(model).eval(), meta
    monkeypatch.setattr(l2world.eval.diagnose.common, "load_run", patched)
    with pytest.raises(ModelError, match="'last-frames' exposes no memory"):
        diagnose_memory(setup["run"], setup["seen"], tmp_path, MemoryConfig(include_seen=True))


@pytest.mark.slow
def test_silhouette_separates_separated_clusters_and_not_mixed_ones():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(4), 30).astype(str)
    apart = rng.normal(size=(120, 20)) + 30 * np.repeat(np.eye(4, 20), 30, axis=0)
    mixed = rng.normal(size=(120, 20))
    cfg = MemoryConfig(pca_dim=10)
    a, m = embed(apart, labels, cfg), embed(mixed, labels, cfg)
    assert a["silhouette"] > 0.8 and a["silhouette_2d"] > 0.5
    assert abs(m["silhouette"]) < 0.1
    assert a["xy"].shape == (120, 2)


def test_memory_map_picks_unseen_envs_with_enough_trajectories():
    envs = np.array([5, 5, 7, 7, 7, 8, 8, 8, 9, 9, 9])
    assert pick_trajectories(envs, {7}, 2, 3, False).tolist() == [5, 6, 7, 8, 9, 10]
    assert pick_trajectories(envs, {7}, 2, 3, True).tolist() == [2, 3, 4, 5, 6, 7]
    with pytest.raises(DiagnoseError, match="needs 4 unseen envs with >= 3"):
        pick_trajectories(envs, {7}, 4, 3, False)


@pytest.mark.slow
def test_memory_map_result(setup, tmp_path):
    cfg = MemoryConfig(n_envs=4, per_env=3, include_seen=True, max_points=20)
    r = _read(diagnose_memory(setup["run"], setup["seen"], tmp_path, cfg))
    assert r["layers"] == [1, 2, 3] and r["stride"] == 10
    assert len(r["env_id"]) == 12 * 20 and len(set(r["env_id"])) == 4
    assert all(r["seen"])
    for lay in r["results"]:
        assert -1 <= lay["silhouette"] <= 1 and len(lay["xy"]) == 240
    with pytest.raises(DiagnoseError, match="eval-seen-4envs"):
        diagnose_memory(setup["run"], setup["seen"], tmp_path, MemoryConfig())  # all seen


# ---------------------------------------------------------------------------- checkpoints

@pytest.mark.slow
def test_checkpoints_are_the_snapshots_and_the_final_save(setup, tmp_path):
    have = run_checkpoints(setup["run"])
    assert list(have) == [2, 4, 6] and have[6].name == "step-0000006.pt"
    paths = diagnose_checkpoints(setup["run"], [setup["seen"], setup["unseen"]], tmp_path,
                                 CheckpointsConfig(contexts=(1, 10)))
    r = _read(paths[1])
    assert r["dataset"] == "eval-scope2" and r["steps"] == [2, 4, 6]
    assert [row["step"] for row in r["rows"]] == [2, 4, 6]
    assert all(row["split"] == "unseen" for row in r["rows"])
    # each step's numbers are those of evaluating that snapshot alone
    alone = evaluate(setup["run"], setup["unseen"], tmp_path / "alone", 512, have[2],
                     progress=False, contexts=(1, 10), horizons=(1,))
    res = read_results([alone])
    late = (res["metric"] == "mse") & (res["t"] >= 101)
    _, env_means = np.unique(res["env_id"][late], return_inverse=True)
    per_env = np.bincount(env_means, res["value"][late]) / np.bincount(env_means)
    assert r["rows"][0]["ranges"][">=101"][0] == pytest.approx(per_env.mean())
    assert r["rows"][0]["ranges"] != r["rows"][2]["ranges"]
    with pytest.raises(DiagnoseError, match="no checkpoint at step 5; saved: 2, 4, 6"):
        diagnose_checkpoints(setup["run"], [setup["seen"]], tmp_path, CheckpointsConfig(steps=(5,)))


# ------------------------------------------------------------------------------------- bme

@pytest.mark.slow
def test_bme_matches_the_simulator_search(setup, tmp_path):
    from l2world.data.format import ShardedDataset
    from l2world.data.generate import load_env_table
    from l2world.eval.diagnose.bme import BMEConfig, diagnose_bme
    r = _read(diagnose_bme(setup["run"], setup["unseen"], tmp_path, BMEConfig(transitions=64)))
    ds = ShardedDataset(setup["unseen"])
    cat = gather(ds, np.arange(len(ds)), None, 0, ["obs", "action", "terminated", "env_id"])
    _, params = load_env_table(setup["run"] / "train_envs.json")
    envs, bme, _ = best_matching_error(cat["obs"], cat["action"], cat["terminated"],
                                       cat["env_id"], params, 64)
    got = dict(zip(r["env_id"], r["bme"]))
    assert len(got) == len(envs) == 256
    for e, b in zip(envs.tolist(), bme.tolist()):
        assert got[str(e)] == pytest.approx(b)
    assert not any(r["seen"]) and 0 <= r["fraction_below"]["unseen"] <= 1


# ------------------------------------------------------------------------ report and CLI

@pytest.mark.slow
def test_the_report_has_a_section_per_diagnostic_present(setup, tmp_path):
    res = tmp_path / "results"
    evaluate(setup["run"], setup["seen"], res, progress=False, horizons=(1,))
    base = report([res], tmp_path / "plain").read_text()
    assert "## Diagnostic" not in base
    diag = res / "diag"
    diagnose_shuffle(setup["run"], setup["seen"], diag, ShuffleConfig(contexts=(10,)))
    diagnose_horizon(setup["run"], setup["seen"], diag, HorizonConfig(windows=(1, 10)))
    md = report([res], tmp_path / "rep").read_text()
    assert "## Diagnostic: shuffle" in md and "## Diagnostic: horizon" in md
    assert "## Diagnostic: memory-map" not in md
    assert (tmp_path / "rep" / "diagnose_shuffle.png").is_file()
    html = (tmp_path / "rep" / "report.html").read_text()
    assert 'id="diagnostic-shuffle"' in html and 'id="diagnostic-horizon"' in html


def test_cli_diagnose_writes_results_and_figures_and_rejects_bad_input(setup, tmp_path, capsys):
    out = tmp_path / "d"
    args = ["--run", str(setup["run"]), "--dataset", str(setup["seen"]), "--out", str(out)]
    assert main(["diagnose", "shuffle", *args, "--contexts", "10", "--fractions", "0.5"]) == 0
    (path,) = out.glob("diagnose-shuffle__tiny4__eval-seen-4envs__step0000006__seed0.json")
    assert path.with_suffix(".png").is_file()
    cmd = _read(path)["command"]
    assert cmd.startswith("l2world diagnose shuffle --run ")
    assert "--fractions 0.5" in cmd and "--contexts 10" in cmd and "--seed" not in cmd
    assert main(["diagnose", "shuffle", *args, "--fractions", "1.5"]) == 2
    assert "shuffle fractions must be in [0, 1]" in capsys.readouterr().err
    assert main(["diagnose", "horizon", *args, "--windows", "500"]) == 2
    assert "none fits" in capsys.readouterr().err
    assert main(["diagnose", "checkpoints", *args, "--steps", "3"]) == 2


# ------------------------------------------------------------ one statistics module

def test_stats_many_curves_at_once_equal_one_at_a_time_and_the_theory_bins():
    from l2world.eval.stats import log_bins, mean_ci, mean_ci_along
    from l2world.theory.mode import log_bins as theory_bins
    x = np.random.default_rng(1).normal(size=(5, 7))
    mean, half = mean_ci_along(x, 0)
    for j in range(7):
        assert (mean[j], half[j]) == pytest.approx(mean_ci(x[:, j]))
    assert (mean_ci_along(x[:1], 0)[1] == 0).all()
    assert theory_bins(32).tolist() == [0, 1, 2, 4, 8, 16, 32] == log_bins(31, 1, 0).tolist()
    assert theory_bins(100).tolist() == [0, 1, 2, 4, 8, 16, 32, 64, 100]


def test_paired_difference_is_taken_per_env_on_the_envs_both_have():
    from l2world.eval.diagnose.checkpoints import paired_difference

    def rows(env, t, value):
        n = len(env)
        return {"metric": np.array(["mse"] * n, dtype=object), "env_id": np.array(env),
                "t": np.array(t), "k": np.ones(n, int), "value": np.array(value, float)}
    a = rows([1, 1, 2, 2, 3], [5, 200, 200, 300, 200], [9.0, 1.0, 2.0, 4.0, 7.0])
    b = rows([1, 2, 2], [150, 200, 150], [0.5, 1.0, 2.0])
    mean, ci, n = paired_difference(a, b, 101, 10**9, "mse")
    assert n == 2 and mean == pytest.approx(((1.0 - 0.5) + (3.0 - 1.5)) / 2)  # env 3: a only
    assert paired_difference(a, b, 1, 4, "mse") is None


# ------------------------------------------------------------ the registry: one file each

def test_a_diagnostic_from_one_file_is_in_the_cli_and_the_report(setup, tmp_path, capsys,
                                                                 monkeypatch):
    """tests/eval/toy_diagnostic.py registers itself on import; nothing else names it."""
    import importlib.util
    from pathlib import Path

    from l2world.eval.diagnose import registry
    registry.diagnostics()  # the built-in ones, before the registry is copied
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    spec = importlib.util.spec_from_file_location(
        "toy_diagnostic", Path(__file__).with_name("toy_diagnostic.py"))
    toy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(toy)
    capsys.readouterr()
    for cmd, want in ((["diagnose", "--help"], f"toy                {toy.HELP}"),
                      (["diagnose", "toy", "--help"], "--steps STEPS")):
        with pytest.raises(SystemExit) as exit_:
            main([*cmd])
        assert exit_.value.code == 0 and want in capsys.readouterr().out
    res = tmp_path / "results"
    evaluate(setup["run"], setup["seen"], res, progress=False, horizons=(1,))
    assert main(["diagnose", "toy", "--run", str(setup["run"]), "--dataset", str(setup["seen"]),
                 "--out", str(res / "diag"), "--steps", "3"]) == 0
    (path,) = (res / "diag").glob("diagnose-toy__*.json")
    assert path.with_suffix(".png").is_file() and _read(path)["config"]["steps"] == 3
    md = report([res], tmp_path / "rep").read_text()
    assert "## Diagnostic: toy" in md and "| run | dataset | split | toy metric |" in md
    assert "l2world diagnose toy --run" in md and "--steps 3" in md
    assert (tmp_path / "rep" / "diagnose_toy.png").is_file()


def test_every_diagnostic_is_in_the_cli_with_its_own_options(capsys):
    from l2world.eval.diagnose.registry import diagnostics
    names = list(diagnostics())
    assert set(names) >= {"shuffle", "checkpoints", "memory-map", "predictive-coding",
                          "horizon", "bme"}
    with pytest.raises(SystemExit):
        main(["diagnose", "--help"])
    listing = capsys.readouterr().out
    assert all(f"  {n} " in listing for n in names)
    for name, flag in (("shuffle", "--fractions"), ("bme", "--t-min"),
                       ("checkpoints", "--steps")):
        with pytest.raises(SystemExit):
            main(["diagnose", name, "--help"])
        assert flag in capsys.readouterr().out
    for argv, error in ((["bme", "--run", "r", "--dataset", "d", "--out", "o", "--metric",
                          "mse"], "unrecognized arguments: --metric"),  # bme has no --metric
                        (["no-such-diagnostic"], "invalid choice")):
        with pytest.raises(SystemExit) as exit_:
            main(["diagnose", *argv])
        assert exit_.value.code == 2 and error in capsys.readouterr().err
