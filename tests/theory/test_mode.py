"""theory.mode: world model parity, training, the lambda fit, the tiny end-to-end run, errors."""

import argparse
import json

import numpy as np
import pytest
import torch

from l2world.config import ConfigError
from l2world.errors import L2WorldError
from l2world.theory.mode import (WorldModel, WorldModelConfig, diagnose, fit_lambda,
                                 load_run, prefix_counts, preset_config, train_model)
from l2world.theory.mode_cli import add_mode_parser


def _parser():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    theory = sub.add_parser("theory").add_subparsers(dest="theory_command")
    add_mode_parser(theory)
    return p


def test_forward_matches_step():
    torch.manual_seed(0)
    m = WorldModel(WorldModelConfig(n_states=5, n_actions=3, d_model=16, n_layers=2,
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
    m = WorldModel(WorldModelConfig(n_states=3, n_actions=2, d_model=16, n_layers=2,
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
        m = WorldModel(WorldModelConfig(n_states=3, n_actions=2, d_model=8, n_layers=1,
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
    curves = {"model": {"seen": model, "unseen": model}, "ER-bayes": {"seen": er, "unseen": er},
              "ER-argmax": {"seen": er, "unseen": er}, "EL-counts": {"seen": el, "unseen": el},
              "EL-bayes": {"seen": el, "unseen": el}}
    d = diagnose(curves, 200)["unseen"]
    assert d["lambda_ci"][0] <= 0.3 <= d["lambda_ci"][1]
    assert fit_lambda(el.mean(0), er.mean(0), el.mean(0)) == pytest.approx(1.0)
    assert fit_lambda(er.mean(0), er.mean(0), el.mean(0)) == pytest.approx(0.0)


def test_tiny_end_to_end(tmp_path):
    a = _parser().parse_args(["theory", "mode", "--out", str(tmp_path), "--preset", "tiny"])
    a.func(a)
    for f in ("mode.json", "mode.png", "mode_vs_envs.png", "report.md", "results/gsa-E2.csv.gz",
              "results/gsa-E16.csv.gz", "runs/gsa-E2/config.json", "runs/gsa-E16/model.pt"):
        assert (tmp_path / f).is_file(), f
    s = json.loads((tmp_path / "mode.json").read_text())
    for d in s["models"].values():
        assert 0 <= d["diagnosis"]["unseen"]["lambda"] <= 1
    # re-diagnose an existing run
    out2 = tmp_path / "again"
    a = _parser().parse_args(["theory", "mode", "--out", str(out2), "--preset", "tiny",
                              "--run", str(tmp_path / "runs/gsa-E2")])
    a.func(a)
    meta, spec, _ = load_run(tmp_path / "runs/gsa-E2")
    assert spec.n_envs == 2 and (out2 / "report.md").is_file()


def test_rerun_keeps_finished_models_and_refuses_another_config(tmp_path):
    from l2world.theory.mode import run_mode

    cfg = preset_config("tiny", env_counts=(2, 3), steps=3, workers=2)
    run_mode(tmp_path, cfg, log=lambda m: None)
    weights = (tmp_path / "runs/gsa-E2/model.pt").read_bytes()
    (tmp_path / "runs/gsa-E3/model.pt").unlink()          # as if killed while training E=3
    lines = []
    run_mode(tmp_path, preset_config("tiny", env_counts=(2, 3), steps=3, workers=1,
                                     bootstrap=10), log=lines.append)
    assert any("gsa-E2: already trained" in m for m in lines)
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


def test_terminated_parallel_run_keeps_finished_models_and_resumes(tmp_path):
    """SIGTERM while two worker processes train: exit 130, every model dir on disk is complete,
    and the same command then trains only what is missing."""
    import signal
    import subprocess
    import sys
    import time

    cmd = [sys.executable, "-m", "l2world.cli", "theory", "mode", "--out", str(tmp_path),
           "--preset", "tiny", "--set", "steps=1500", "env_counts=[2,3,5]", "workers=2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not list(tmp_path.glob("runs/*/model.pt")) and time.time() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err, err
    done = {p.parent.name for p in tmp_path.glob("runs/*/model.pt")}
    assert done and done < {"gsa-E2", "gsa-E3", "gsa-E5"}
    for d in tmp_path.glob("runs/*"):                   # no half-written run dirs
        assert (d / "model.pt").is_file() == (d / "config.json").is_file()
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    assert all(f"{n}: already trained" in out for n in done), out
    assert (tmp_path / "report.md").is_file()


def test_terminated_single_process_run_exits_130(tmp_path):
    """One model, trained in the CLI's own process: SIGTERM also ends it with exit 130 and
    leaves no half-written run dir."""
    import signal
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "l2world.cli", "theory", "mode", "--out", str(tmp_path),
           "--preset", "tiny", "--set", "steps=5000", "env_counts=[2]"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stdout:                             # wait until training is under way
        if "step" in line and "loss" in line:
            break
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err, err
    assert not (tmp_path / "runs/gsa-E2/model.pt").exists()
    assert not (tmp_path / "runs/gsa-E2/config.json").exists()
