import argparse
import json

import numpy as np
import pytest

from l2world.config import ConfigError, build
from l2world.eval.results import read_results
from l2world.theory.cli import add_parser
from l2world.theory.sweeps import (MODELS, PRESETS, BoundsConfig, _bound_of, check_family,
                                   run_family, summarise, write_family)


def _cfg(**kw):
    return build(BoundsConfig, PRESETS, ["tiny"], kw)


@pytest.fixture(scope="module")
def run():
    """A family whose unseen envs include KL-closest != TV-closest cases, up to T = 10^7."""
    cfg = _cfg(n_envs=16, n_states=2, n_unseen=4, t_max=10 ** 7)
    return cfg, run_family(cfg.spec(), 0.0, cfg)


@pytest.mark.parametrize("kw,field", [({"delta": 0.0}, "BoundsConfig.delta"),
                                      ({"repeats": 1}, "BoundsConfig.repeats"),
                                      ({"sweep_envs": []}, "BoundsConfig.sweep_envs"),
                                      ({"sweep_complexity": [[1, 2]]}, "FamilySpec.n_states"),
                                      ({"sweep_complexity": [[3]]}, "sweep_complexity"),
                                      ({"sweep_diversity": [2.0]}, "FamilySpec.diversity"),
                                      ({"sweep_iwl": [-0.1]}, "BoundsConfig.sweep_iwl")])
def test_bad_config_names_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        _cfg(**kw)


def test_unknown_key_and_preset():
    with pytest.raises(ConfigError, match="valid: base_concentration"):
        _cfg(n_env=3)
    with pytest.raises(ConfigError, match="valid: cpu, tiny, paper"):
        build(BoundsConfig, PRESETS, ["huge"])


def test_run_family_deterministic():
    cfg = _cfg(t_max=100)
    a, b = run_family(cfg.spec(), 0.0, cfg), run_family(cfg.spec(), 0.0, cfg)
    c = run_family(cfg.spec(seed=1), 0.0, _cfg(t_max=100, seed=1))
    for m in MODELS:
        np.testing.assert_array_equal(a.splits["unseen"]["tv"][m], b.splits["unseen"]["tv"][m])
        assert not np.allclose(a.splits["unseen"]["tv"][m], c.splits["unseen"]["tv"][m])
    # common random numbers: a family sharing e0 (here |E| = 9 vs 4) sees the same contexts
    d = run_family(cfg.spec(n_envs=9), 0.0, cfg)
    for split in ("seen", "unseen"):
        np.testing.assert_array_equal(a.splits[split]["tv"]["EL-counts"],
                                      d.splits[split]["tv"]["EL-counts"])


def test_every_point_holds_or_is_reported(run):
    cfg, r = run
    checks = check_family(r, cfg.delta)
    reported = {(v["split"], v["env_id"], v["t"])
                for v in checks["ER-argmax mean <= bound-ER"]["violations"]}
    for split, s in r.splits.items():
        mean = s["tv"]["ER-argmax"].mean(1)
        for j, env in enumerate(s["ids"]):
            over = mean[j] > s["bound_er"][j] + 1e-12
            assert {t for t in r.t[over]} == {t for (sp, e, t) in reported
                                              if sp == split and e == env}
    valid = r.t > r.constants.el_t_min
    q = np.quantile(r.splits["unseen"]["tv"]["EL-counts"], 1 - cfg.delta, axis=1)
    assert (q[:, valid] <= r.bound_el[valid]).all()
    assert all(not checks[k]["violations"] for k in checks if k.startswith("EL"))
    n_e0 = len(r.splits["seen"]["ids"]) + len(r.splits["unseen"]["ids"])
    assert checks["EL-counts mean <= bound-EL"]["n_points"] == n_e0 * valid.sum()


def test_er_bound_fails_where_kl_closest_is_not_tv_closest(run):
    """A finding, not a bug: the proof equates the KL-closest training env (where argmax
    recognition converges) with the TV-closest one; where they differ the measured error
    tends to TV(p_kl_env, p_e0) > BME and crosses the bound at er_bound_fails_beyond_t."""
    cfg, r = run
    summary = summarise(r, cfg.delta)
    envs = {e["env_id"]: e for e in summary["splits"]["unseen"]["envs"]}
    bad = summary["checks"]["ER-argmax mean <= bound-ER"]["violations"]
    assert bad and all(v["split"] == "unseen" for v in bad)
    for v in bad:
        e = envs[v["env_id"]]
        assert not e["kl_env_is_bme_env"] and v["t"] > e["er_bound_fails_beyond_t"]
        assert v["significant"]
    for e in envs.values():
        t_fail = e["er_bound_fails_beyond_t"]
        hit = {v["t"] for v in bad if v["env_id"] == e["env_id"]}
        assert hit == {t for t in r.t if t_fail is not None and t > t_fail}
    assert summary["splits"]["unseen"]["crossing"]["measured_argmax"]["kind"] == "cross"
    assert summary["splits"]["seen"]["tv_at_t_max"]["ER-argmax"] == 0.0
    # the counts of e0 whose closest envs differ are those of best_match
    m = r.splits["unseen"]["match"]
    assert summary["splits"]["unseen"]["closest_differ"] == {
        "n": 4, "forward_kl_vs_tv": int((m["kl_env"] != m["bme_env"]).sum()),
        "reverse_kl_vs_tv": int((m["rkl_env"] != m["bme_env"]).sum())}
    assert summary["splits"]["unseen"]["closest_differ"]["forward_kl_vs_tv"] == len(
        [e for e in envs.values() if not e["kl_env_is_bme_env"]]) > 0
    assert summary["splits"]["seen"]["closest_differ"] == {
        "n": 2, "forward_kl_vs_tv": 0, "reverse_kl_vs_tv": 0}


def test_constructed_violations_are_reported(run):
    cfg, r = run
    s = r.splits["unseen"]
    i = int(np.nonzero(r.t > r.constants.el_t_min)[0][0])
    k = 3
    saved = s["tv"]["EL-counts"].copy(), s["tv"]["ER-argmax"].copy()
    try:
        s["tv"]["EL-counts"][1, :, i] = r.bound_el[i] + 0.1
        s["tv"]["ER-argmax"][2, :, k] = s["bound_er"][2, k] + 0.05
        checks = check_family(r, cfg.delta)
    finally:
        s["tv"]["EL-counts"][:], s["tv"]["ER-argmax"][:] = saved
    for name in ("EL-counts mean <= bound-EL", "EL-counts q95% <= bound-EL"):
        (v,) = checks[name]["violations"]
        assert (v["env_id"], v["t"]) == (s["ids"][1], r.t[i])
        assert v["excess"] == pytest.approx(0.1) and v["significant"]
    er = [v for v in checks["ER-argmax mean <= bound-ER"]["violations"] if v["t"] == r.t[k]]
    assert [(v["env_id"], round(v["excess"], 9)) for v in er] == [(s["ids"][2], 0.05)]


def test_results_files_round_trip(run, tmp_path):
    cfg, r = run
    agg, rep = write_family(r, tmp_path, cfg.delta)
    a, b = read_results([agg]), read_results([rep])
    nT, U, R = len(r.t), 4, cfg.repeats
    assert (b["metric"] == "tv").all() and len(b["value"]) == len(MODELS) * (U + 2) * R * nT
    assert set(a["model"]) == {*MODELS, "bound-ER", "bound-EL"}
    assert set(a["dataset"]) == {"seen", "unseen"} and (a["train_set"] == r.label).all()
    assert ((a["dataset"] == "seen") == (a["seen"] == 1)).all()
    env, t = r.splits["unseen"]["ids"][1], r.t[5]
    m = (b["model"] == "EL-counts") & (b["env_id"] == env) & (b["t"] == t)
    assert sorted(b["trajectory"][m]) == list(range(R))
    sel = (a["model"] == "EL-counts") & (a["env_id"] == env) & (a["t"] == t)
    assert a["value"][sel & (a["metric"] == "tv")][0] == pytest.approx(b["value"][m].mean(),
                                                                       rel=1e-5)
    bme = a["value"][(a["metric"] == "bme") & (a["env_id"] == env)]
    assert bme == pytest.approx(r.splits["unseen"]["match"]["bme"][1], rel=1e-5)
    bound = a["value"][(a["model"] == "bound-ER") & (a["metric"] == "bound")
                       & (a["env_id"] == env)]
    np.testing.assert_allclose(bound, _bound_of(r, "unseen", "ER-argmax")[1], rtol=1e-5)


def _parse(argv):
    p = argparse.ArgumentParser(prog="l2world")
    add_parser(p.add_subparsers(dest="command", required=True))
    return p.parse_args(argv)


@pytest.mark.slow
def test_cli_smoke(tmp_path, capsys):
    out = tmp_path / "theory"
    a = _parse(["theory", "bounds", "--preset", "tiny", "--out", str(out), "--sweep",
                "envs,iwl", "--seed", "3", "--set", "t_max=3000", "--no-progress"])
    a.func(a)
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["sweeps"]) == ["envs", "iwl"] and summary["config"]["seed"] == 3
    assert json.loads((out / "config.json").read_text())["t_max"] == 3000
    assert len(summary["families"]) == 4           # E=4 with eps=0 is in both sweeps
    assert len(list((out / "results").glob("*.csv.gz"))) == 8
    for name in ("report.md", "table.md", "fig_sweep_envs.png", "fig_sweep_iwl.png"):
        assert (out / name).stat().st_size > 0
    assert "| family | alpha |" in (out / "report.md").read_text()
    assert "bound-violating points" in capsys.readouterr().out


@pytest.mark.parametrize("argv,match", [(["--sweep", "size"], "unknown sweep 'size'"),
                                        (["--preset", "huge"], "unknown preset"),
                                        (["--set", "repeats=1"], "BoundsConfig.repeats")])
def test_cli_bad_input(tmp_path, argv, match):
    a = _parse(["theory", "bounds", "--out", str(tmp_path), *argv])
    with pytest.raises(ConfigError, match=match):
        a.func(a)


def test_cli_needs_a_theory_command():
    with pytest.raises(SystemExit):
        _parse(["theory"])
