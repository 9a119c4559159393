"""theory.mode: world model parity, training, the lambda fit, the tiny end-to-end run, errors."""

import argparse
import json

import numpy as np
import pytest
import torch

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
              "ER-argmax": {"seen": er, "unseen": er}, "EL-counts": {"seen": el, "unseen": el}}
    d = diagnose(curves, 200)["unseen"]
    assert d["lambda_ci"][0] <= 0.3 <= d["lambda_ci"][1]
    assert fit_lambda(el.mean(0), er.mean(0), el.mean(0)) == pytest.approx(1.0)
    assert fit_lambda(er.mean(0), er.mean(0), el.mean(0)) == pytest.approx(0.0)


def test_tiny_end_to_end(tmp_path):
    a = _parser().parse_args(["theory", "mode", "--out", str(tmp_path), "--preset", "tiny"])
    a.func(a)
    for f in ("mode.json", "mode.png", "report.md", "results/gsa-E2.csv.gz",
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


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        a = _parser().parse_args(["theory", "mode", "--out", str(tmp_path), "--preset", "huge"])
        a.func(a)
    with pytest.raises(L2WorldError, match="not a mode run directory") as e:
        a = _parser().parse_args(["theory", "mode", "--out", str(tmp_path), "--run",
                                  str(tmp_path)])
        a.func(a)
    assert "\n" not in str(e.value)
