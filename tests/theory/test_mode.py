"""theory.mode: world model parity, training, the lambda fit and the verdict, the tiny
end-to-end run, training seeds, deterministic interrupts, errors."""

import argparse
import json

import numpy as np
import pytest
import torch

from l2world.config import ConfigError
from l2world.errors import L2WorldError
from l2world.eval.results import read_results
from l2world.theory.mode import (REFERENCES, SignalAt, TokenModel, TokenModelConfig,
                                 diagnose, evaluate_run, fit_lambda, load_run, log_bins,
                                 prefix_counts, preset_config, run_mode, train_model, verdict)
from l2world.theory.mode_cli import add_mode_parser


def _parser():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    theory = sub.add_parser("theory").add_subparsers(dest="theory_command")
    add_mode_parser(theory)
    return p


def test_forward_matches_step():
    torch.manual_seed(0)
    m = TokenModel(TokenModelConfig(n_states=5, n_actions=3, d_model=16, n_layers=2,
                                    n_heads=2, n_slots=4)).eval()
    s, a = torch.randint(0, 5, (3, 37)), torch.randint(0, 3, (3, 37))
    with torch.no_grad():
        full = torch.softmax(m(s, a)[0], -1)
        state, steps = None, []
        for t in range(37):
            y, state = m.step(s[:, t], a[:, t], state)
            steps.append(torch.softmax(y, -1))
    torch.testing.assert_close(torch.stack(steps, 1), full, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("token", ["transition", "state-action"])
def test_segments_continue_exactly(token):
    """forward over two segments with the carried state == one forward == step by step."""
    torch.manual_seed(1)
    m = TokenModel(TokenModelConfig(n_states=3, n_actions=2, d_model=16, n_layers=2,
                                    n_heads=2, n_slots=4, token=token)).eval()
    s, a = torch.randint(0, 3, (2, 41)), torch.randint(0, 2, (2, 41))
    with torch.no_grad():
        full, _ = m(s, a)
        y1, state = m(s[:, :17], a[:, :17])
        y2, _ = m(s[:, 17:], a[:, 17:], state)
        state, steps = None, []
        for t in range(41):
            y, state = m.step(s[:, t], a[:, t], state)
            steps.append(y)
    torch.testing.assert_close(torch.cat([y1, y2], 1), full, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(torch.stack(steps, 1), full, atol=1e-5, rtol=1e-4)


def test_transition_token_sees_the_previous_step():
    """With the transition token the first layer's input at t depends on (s_{t-1}, a_{t-1});
    with the state-action token it does not."""
    torch.manual_seed(2)
    for token, differs in (("transition", True), ("state-action", False)):
        m = TokenModel(TokenModelConfig(n_states=3, n_actions=2, d_model=8, n_layers=1,
                                        n_heads=2, n_slots=2, token=token))
        s, a = torch.tensor([[0, 1], [2, 1]]), torch.tensor([[0, 1], [1, 1]])
        x = m._tokens(s, a, *m._previous(s, a, None))
        assert torch.allclose(x[0, 1], x[1, 1]) != differs


def test_unknown_token_is_rejected():
    with pytest.raises(ConfigError, match="token"):
        preset_config("tiny", token="bytes")
    with pytest.raises(ConfigError, match="steps"):
        preset_config("tiny", ["steps=many"])


def test_training_lowers_loss():
    cfg = preset_config("tiny", steps=40)
    _, losses = train_model(cfg, 2)
    assert np.mean(losses[-8:]) < np.mean(losses[:4]) - 0.05


def test_prefix_counts_exclude_current():
    st = np.array([[0, 1, 1, 0]])
    ac = np.array([[1, 0, 1]])
    c = prefix_counts(st, ac, 2, 2)
    assert c[0, 0].sum() == 0 and c[0, 1, 0, 1, 1] == 1 and c[0, 2].sum() == 2


def test_lambda_recovers_mixture():
    rng = np.random.default_rng(0)
    t = np.arange(1, 9)
    er = 0.3 + 0.5 / t + rng.normal(0, 0.01, (10, 8))
    el = 1.0 / np.sqrt(t) + rng.normal(0, 0.01, (10, 8))
    model = 0.3 * el + 0.7 * er + rng.normal(0, 0.005, (10, 8))
    assert fit_lambda(model.mean(0), er.mean(0), el.mean(0)) == pytest.approx(0.3, abs=0.03)
    d = diagnose(_curves(model, er, el, np.full_like(er, 0.9)), 200)["unseen"]
    assert d["lambda_ci"][0] <= 0.3 <= d["lambda_ci"][1]
    assert fit_lambda(el.mean(0), er.mean(0), el.mean(0)) == pytest.approx(1.0)
    assert fit_lambda(er.mean(0), er.mean(0), el.mean(0)) == pytest.approx(0.0)


def test_lambda_is_the_projection_and_clips_outside_the_segment():
    """Exact values: an interior mixture gives its weight; a curve past either end gives that
    end (not the unclipped projection, -0.5 or 1.5); ER = EL gives 0.5."""
    er, el = np.array([0.4, 0.3, 0.3, 0.2]), np.array([0.3, 0.2, 0.1, 0.05])
    assert fit_lambda(0.7 * el + 0.3 * er, er, el) == pytest.approx(0.7, abs=1e-12)
    off = np.array([0.01, -0.01, 0.0, 0.0])         # orthogonal to el - er: no effect
    assert np.dot(off, el - er) == pytest.approx(0)
    assert fit_lambda(0.7 * el + 0.3 * er + off, er, el) == pytest.approx(0.7, abs=1e-12)
    assert fit_lambda(er - 0.5 * (el - er), er, el) == 0.0
    assert fit_lambda(el + 0.5 * (el - er), er, el) == 1.0
    assert fit_lambda(er, er, er) == 0.5


def _curves(model, er, el, prior):
    both = lambda x: {"seen": x, "unseen": x}          # noqa: E731
    return {"model": both(model), "ER-bayes": both(er), "EL-bayes": both(el),
            "ER-argmax": both(er), "EL-counts": both(el), "prior": both(prior)}


def test_verdict_uses_the_distance_to_the_prior():
    t = np.arange(1, 9)
    er, el = np.tile(0.3 / t, (4, 1)), np.tile(0.3 / np.sqrt(t), (4, 1))
    prior = np.full((4, 8), 0.32)
    assert diagnose(_curves(er, er, el, prior), 10)["seen"]["verdict"] == "ER"
    assert diagnose(_curves(el, er, el, prior), 10)["seen"]["verdict"] == "EL"
    d = diagnose(_curves(prior, er, el, prior), 10)["seen"]
    # flat at the prior: the projection puts it at the EL end, the verdict does not
    assert d["lambda"] > 0.5 and d["distance"]["prior"] == 0 and d["verdict"] == "no ICL"
    assert verdict({"ER-bayes": 0.1, "EL-bayes": 0.2, "prior": 0.1}) == "ER"   # ties: not
    assert verdict({"ER-bayes": 0.3, "EL-bayes": 0.2, "prior": 0.1}) == "no ICL"


class _PriorModel(torch.nn.Module):
    """A world model that ignores its context: it predicts the mean of the training envs."""

    def __init__(self, train):
        super().__init__()
        self.logp = torch.log(torch.from_numpy(train.mean(0)))

    def forward(self, states, actions, state=None):
        return self.logp[states, actions], state


def test_context_ignoring_model_gets_no_icl(tmp_path):
    from l2world.theory.mdp import make_family

    cfg = preset_config("tiny", n_seen_eval=4, n_unseen=4, seq_len=64)
    spec = cfg.spec(16)
    curves = evaluate_run(_PriorModel(make_family(spec).train), spec, cfg,
                          tmp_path / "r.csv.gz", "prior-model")
    d = diagnose(curves, 50)
    for split in ("seen", "unseen"):
        assert d[split]["distance"]["prior"] < 1e-12, d[split]
        assert d[split]["verdict"] == "no ICL", d[split]
    # what the lambda fit alone says of it on seen envs: "EL"
    assert d["seen"]["lambda"] > 0.9


@pytest.mark.slow
def test_tiny_end_to_end(tmp_path):
    a = _parser().parse_args(["theory", "mode", "--out", str(tmp_path), "--preset", "tiny"])
    a.func(a)
    for f in ("mode.json", "mode.png", "mode_vs_envs.png", "report.md", "results/gsa-E2.csv.gz",
              "results/gsa-E16.csv.gz", "runs/gsa-E2/config.json", "runs/gsa-E16/model.pt"):
        assert (tmp_path / f).is_file(), f
    s = json.loads((tmp_path / "mode.json").read_text())
    for name, d in s["models"].items():
        res = read_results([tmp_path / f"results/{name}.csv.gz"])
        edges = log_bins(32)
        for sp, r in d["diagnosis"].items():
            # the binned curves are the results rows, averaged per env and bin then over envs
            for k in ("model", *REFERENCES):
                m = (res["model"] == (name if k == "model" else k)) & (
                    res["dataset"] == f"mode-{sp}")
                per_env = [[res["value"][m & (res["env_id"] == e) & (res["t"] >= lo)
                                         & (res["t"] < hi)].mean()
                            for lo, hi in zip(edges[:-1], edges[1:])]
                           for e in dict.fromkeys(res["env_id"][m])]
                # (the results file stores 7 significant digits)
                np.testing.assert_allclose(np.mean(per_env, 0), d["curves"][k][sp]["mean"],
                                           rtol=1e-5)
            # lambda, distances and verdict are those of the curves in mode.json
            c = {k: np.array(d["curves"][k][sp]["mean"]) for k in ("model", *REFERENCES)}
            assert r["lambda"] == pytest.approx(fit_lambda(c["model"], c["ER-bayes"],
                                                           c["EL-bayes"]), abs=1e-12)
            dist = {k: float(np.sqrt(((c["model"] - c[k]) ** 2).mean())) for k in REFERENCES}
            assert r["distance"] == pytest.approx(dist, abs=1e-12)
            assert r["verdict"] == verdict(dist)
    assert "| verdict |" in (tmp_path / "report.md").read_text()
    # re-diagnose an existing run
    out2 = tmp_path / "again"
    a = _parser().parse_args(["theory", "mode", "--out", str(out2), "--preset", "tiny",
                              "--run", str(tmp_path / "runs/gsa-E2")])
    a.func(a)
    meta, spec, _ = load_run(tmp_path / "runs/gsa-E2")
    assert spec.n_envs == 2 and (out2 / "report.md").is_file()


@pytest.mark.slow
def test_rerun_keeps_finished_models_and_refuses_another_config(tmp_path):
    from l2world.theory.mode import run_mode

    cfg = preset_config("tiny", env_counts=(2, 3), steps=3, workers=2)
    run_mode(tmp_path, cfg, log=lambda m: None)
    weights = (tmp_path / "runs/gsa-E2/model.pt").read_bytes()
    (tmp_path / "runs/gsa-E3/model.pt").unlink()          # as if killed while training E=3
    lines = []
    run_mode(tmp_path, preset_config("tiny", env_counts=(2, 3), steps=3, workers=1,
                                     bootstrap=10), log=lines.append)
    assert any(m.startswith("complete, kept: ") and "train gsa-E2" in m for m in lines)
    assert any("training gsa-E3" in m for m in lines)
    assert (tmp_path / "runs/gsa-E2/model.pt").read_bytes() == weights
    assert (tmp_path / "runs/gsa-E3/model.pt").is_file()
    with pytest.raises(L2WorldError, match=r"gsa-E2: trained with another config \(differs in "
                                           r"steps\)"):
        run_mode(tmp_path, preset_config("tiny", env_counts=(2,), steps=4), log=lambda m: None)


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        a = _parser().parse_args(["theory", "mode", "--out", str(tmp_path), "--preset", "huge"])
        a.func(a)
    with pytest.raises(L2WorldError, match="not a mode run directory") as e:
        a = _parser().parse_args(["theory", "mode", "--out", str(tmp_path), "--run",
                                  str(tmp_path)])
        a.func(a)
    assert "\n" not in str(e.value)


@pytest.mark.slow
def test_few_env_model_recognises_and_many_env_model_learns_in_context(tmp_path):
    """1-layer models on a 3-state Markov-chain family. Trained on 2 envs, the model's unseen
    curve tracks ER-bayes, not EL-bayes (measured RMS distance 0.012 against 0.200). Trained on
    512 envs, late in the trajectory its unseen TV is well below the context-free prior's
    (measured 0.154 against 0.291; EL-bayes 0.125)."""
    from l2world.theory.mode import evaluate_run

    kw = dict(n_states=3, n_actions=1, d_model=16, n_layers=1, n_heads=2, n_slots=4,
              steps=300, batch_size=16, seq_len=64, eval_trajectories=8, n_unseen=6,
              n_seen_eval=2)
    out = {}
    for E in (2, 512):
        cfg = preset_config("tiny", env_counts=(E,), **kw)
        model, _ = train_model(cfg, E)
        out[E] = evaluate_run(model.eval(), cfg.spec(E), cfg, tmp_path / f"{E}.csv.gz", "m")
    d = diagnose(out[2], 10)["unseen"]["distance"]
    assert d["ER-bayes"] < 0.5 * d["EL-bayes"], d
    late = {k: out[512][k]["unseen"][:, -2:].mean() for k in ("model", "prior", "EL-bayes")}
    assert late["model"] < late["prior"] - 0.08, late


@pytest.mark.slow
def test_terminated_parallel_run_keeps_finished_models_and_resumes(tmp_path):
    """SIGTERM while worker processes train, sent at a known step: the third model's worker
    signals the parent at its step 2 and then waits, so it can never finish, and it only
    starts once one of the first two has finished. Every model dir on disk is complete, and
    the same command then trains only what is missing."""
    cfg = preset_config("tiny", env_counts=(2, 3, 5), steps=6, workers=2, bootstrap=10)
    with pytest.raises(KeyboardInterrupt, match="terminated"):
        run_mode(tmp_path, cfg, log=lambda m: None, on_step=SignalAt(5, 2, parent=True))
    done = {p.parent.name for p in tmp_path.glob("runs/*/model.pt")}
    assert done & {"gsa-E2", "gsa-E3"} and "gsa-E5" not in done, done
    for d in tmp_path.glob("runs/*"):                   # no half-written run dirs
        assert (d / "model.pt").is_file() == (d / "config.json").is_file()
    lines = []
    run_mode(tmp_path, cfg, log=lines.append)
    kept = [m for m in lines if m.startswith("complete, kept: ")]
    assert all(any(f"train {n}" in m for m in kept) for n in done), lines
    assert (tmp_path / "runs/gsa-E5/model.pt").is_file() and (tmp_path / "report.md").is_file()


@pytest.mark.slow
def test_terminated_single_process_run_exits_130_and_resumes_to_the_same_model(
        tmp_path, monkeypatch, capsys):
    """One model, trained in the CLI's own process: SIGTERM at its step 3 ends the command
    with exit 130 after a checkpoint (the one training loop), leaves no half-written model,
    and the same command resumes it to the weights and losses of an uninterrupted run."""
    from l2world import cli
    from l2world.theory import mode

    args = ["theory", "mode", "--preset", "tiny", "--set", "steps=12", "env_counts=[2]"]
    train = mode.train_model
    with monkeypatch.context() as m:
        m.setattr(mode, "train_model", lambda *a, **k: train(
            *a, **{**k, "on_step": SignalAt(2, 3)}))
        assert cli.main(args + ["--out", str(tmp_path / "k")]) == 130
    assert "interrupted: stopped at step 3; checkpoint saved" in capsys.readouterr().err
    run = tmp_path / "k/runs/gsa-E2"
    assert not (run / "model.pt").exists() and not (run / "config.json").exists()
    assert torch.load(run / "ckpt.pt", weights_only=False)["step"] == 3
    with pytest.raises(L2WorldError, match="a checkpoint of another config .differs in lr"):
        train_model(preset_config("tiny", steps=12, env_counts=(2,), lr=0.5), 2, run=run)
    assert cli.main(args + ["--out", str(tmp_path / "k")]) == 0
    assert cli.main(args + ["--out", str(tmp_path / "full")]) == 0
    full = tmp_path / "full/runs/gsa-E2"
    a, b = (torch.load(d / "model.pt", weights_only=True) for d in (full, run))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    meta = json.loads((run / "config.json").read_text())
    assert meta["losses"] == json.loads((full / "config.json").read_text())["losses"]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, 13))  # every step logged once
    assert [r["loss"] for r in rows] == meta["losses"] and not (run / "ckpt.pt").exists()


@pytest.mark.slow
def test_seeds_train_each_env_count_and_aggregate_over_seeds(tmp_path):
    """--seeds 2: seed 0 is the single-seed model (same bytes as a seeds=1 run), seed 1 a
    different one on the same family; the seed interval is the t-interval of the seeds'
    lambdas; the figure and the seed table are written."""
    from scipy import stats

    from l2world.theory.mode_report import over_seeds

    a = _parser().parse_args(["theory", "mode", "--out", str(tmp_path), "--preset", "tiny",
                              "--seeds", "2", "--set", "steps=8", "bootstrap=10", "workers=1"])
    a.func(a)
    single = tmp_path / "single"
    run_mode(single, preset_config("tiny", env_counts=(2,), steps=8, bootstrap=10),
             log=lambda m: None)
    w0 = torch.load(tmp_path / "runs/gsa-E2/model.pt")
    w1 = torch.load(tmp_path / "runs/gsa-E2-s1/model.pt")
    ws = torch.load(single / "runs/gsa-E2/model.pt")
    assert all(torch.equal(w0[k], ws[k]) for k in w0)
    assert not all(torch.equal(w0[k], w1[k]) for k in w0)
    m1, spec1, _ = load_run(tmp_path / "runs/gsa-E16-s1")
    assert m1["mode"]["train_seed"] == 1 and spec1 == preset_config("tiny").spec(16)
    s = json.loads((tmp_path / "mode.json").read_text())
    assert set(s["models"]) == {"gsa-E2", "gsa-E2-s1", "gsa-E16", "gsa-E16-s1"}
    assert s["by_envs"] == json.loads(json.dumps(over_seeds(s)))
    r = s["by_envs"]["16"]["unseen"]
    lams = [s["models"][n]["diagnosis"]["unseen"]["lambda"] for n in ("gsa-E16", "gsa-E16-s1")]
    assert r["lambda_seeds"] == lams and r["seeds"] == [0, 1]
    half = stats.t.ppf(0.975, 1) * np.std(lams, ddof=1) / np.sqrt(2)
    assert r["lambda_ci_seeds"] == pytest.approx(np.clip(
        [np.mean(lams) - half, np.mean(lams) + half], 0, 1).tolist())
    assert (tmp_path / "mode_vs_envs.png").is_file()
    assert "lambda per seed" in (tmp_path / "report.md").read_text()
    with pytest.raises(ConfigError, match="seeds"):
        preset_config("tiny", seeds=0)
