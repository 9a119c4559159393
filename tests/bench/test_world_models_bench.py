"""``l2world bench model``'s world-model rows: every registered baseline next to L2World, with
the parameter counts of the models ``l2world train`` builds (no speed thresholds)."""

import pytest

from l2world.bench.model import bench_model_from_args
from l2world.bench.world_models import bench_world_models, family_spec, parameter_count
from l2world.cli import parser
from l2world.config import ConfigError
from l2world.run_config import build_run_config
from l2world.runs import build_model


def test_rows_count_the_parameters_of_the_trained_models():
    rows = bench_world_models(("tiny",), repeats=1, decode_steps=2)
    assert [r["model"] for r in rows] == ["l2world-raw", "dreamer", "nwm"]
    for r in rows:
        model = build_model(build_run_config(r["model"], ("cartpole", "tiny")), family_spec("raw"))
        assert r["params"] == parameter_count(model)
        assert r["params_ratio"] == pytest.approx(r["params"] / rows[0]["params"])
        assert r["train_frames_per_s"] > 0 and r["infer_ms_per_step"] > 0
        assert len(r["train_seconds_all"]) == 1


def test_cpu_presets_are_sized_within_1_5x_of_l2world():
    for presets, kind, ours in ((("cartpole", "cpu"), "raw", "l2world-raw"),
                                (("maze-cpu",), "latent", "l2world-image")):
        n = {m: parameter_count(build_model(build_run_config(m, presets), family_spec(kind)))
             for m in (ours, "dreamer", "nwm")}
        for m in ("dreamer", "nwm"):
            assert 1 / 1.5 <= n[m] / n[ours] <= 1.5, (presets, m, n)


def test_unknown_preset_and_the_off_flag():
    with pytest.raises(ConfigError, match="valid: cpu, maze-cpu, tiny, maze-raw-cpu"):
        bench_world_models(("nope",))
    args = parser().parse_args(["bench", "model", "--no-world-models", "--no-memory",
                                "--seq-lens", "17", "--tokens-per-batch", "34", "--d-model", "8",
                                "--heads", "2", "--slots", "2", "--layers", "1", "--repeats", "1",
                                "--positions", "3", "--decode-steps", "1", "--threads", "1"])
    assert bench_model_from_args(args)["world_models"] == []


def test_lever_rows_build_each_recall_lever(monkeypatch):
    """The maze-raw-cpu rows: L2World with each recall lever and the transformer, on the
    top-down raw spec (here at T = 12, to stay fast)."""
    import l2world.bench.world_models as wm
    monkeypatch.setitem(wm.FAMILIES, "maze-raw-cpu", (("maze-raw-cpu",), "topdown-raw",
                                                      "l2world-raw", 12))
    rows = bench_world_models(("maze-raw-cpu",), repeats=1, decode_steps=2)
    assert [r["model"] for r in rows] == [label for label, _, _ in wm.LEVER_ROWS]
    assert rows[3]["config"]["mixers"] == "ag" and rows[4]["registered_model"] == "transformer"
    assert rows[-1]["config"]["n_slots"] == 256 and rows[-1]["params"] > rows[0]["params"]
    assert all(r["train_frames_per_s"] > 0 for r in rows)
