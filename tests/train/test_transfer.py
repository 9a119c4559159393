"""Transfer to a new domain: init_from across action spaces (a new action encoder, and only
that), and the whole `l2world transfer` chain (maze run -> MiniWorld) at the tiniest scale."""

import json

import pytest
import torch

from helpers import tiny_config
from l2world.data.spec import DataSpec
from l2world.data.format import write_json_atomic
from l2world.runs import RunError, build_model
from l2world.train.run import init_from


def _source(tmp_path, spec):
    cfg = tiny_config("l2world-raw", ("cartpole", "tiny"), seed=1)
    model = build_model(cfg, spec)
    model.prepare()
    run = tmp_path / "src"
    run.mkdir()
    torch.save({"model": model.state_dict()}, run / "ckpt.pt")
    write_json_atomic(run / "config.json", {"spec": spec.to_dict()})
    return run, model.state_dict()


def _spec(n_actions, obs=4):
    return DataSpec("raw", "obs", (obs,), "float32", n_actions)


def test_init_from_another_action_space_reinitialises_the_action_encoder_only(tmp_path, capsys):
    run, theirs = _source(tmp_path, _spec(17))
    model = build_model(tiny_config("l2world-raw", ("cartpole", "tiny")), _spec(3))
    model.prepare()
    fresh = {k: v.clone() for k, v in model.state_dict().items()}
    info = init_from(model, run)
    mine = model.state_dict()
    assert info["reinitialised"] == ["act_enc.weight"]
    assert mine["act_enc.weight"].shape[0] == 3
    assert torch.equal(mine["act_enc.weight"], fresh["act_enc.weight"])
    for k in info["loaded"]:
        assert torch.equal(mine[k], theirs[k]), k
    assert set(info["loaded"]) == set(mine) - {"act_enc.weight"}
    out = capsys.readouterr().out
    assert "new action encoder (act_enc.weight reinitialised)" in out and "17 actions" in out


def test_init_from_refuses_other_shape_mismatches(tmp_path):
    run, _ = _source(tmp_path, _spec(17))
    model = build_model(tiny_config("l2world-raw", ("cartpole", "tiny")), _spec(3, obs=5))
    model.prepare()
    with pytest.raises(RunError, match=r"obs_enc.*only the action encoder may differ"):
        init_from(model, run)


def test_init_from_the_same_action_space_reinitialises_nothing(tmp_path, capsys):
    run, _ = _source(tmp_path, _spec(2))
    model = build_model(tiny_config("l2world-raw", ("cartpole", "tiny")), _spec(2))
    model.prepare()
    assert init_from(model, run)["reinitialised"] == []
    assert "new action encoder" not in capsys.readouterr().out


@pytest.mark.slow
def test_transfer_chain_tiny(tmp_path, monkeypatch):
    from l2world.envs.miniworld import MiniWorldUnavailable, load_miniworld
    try:
        load_miniworld()
    except MiniWorldUnavailable as e:  # pragma: no cover
        pytest.skip(str(e))
    from l2world.config import build
    from l2world.data.format import ShardedDataset
    from l2world.data.maze import generate_maze
    from l2world.data.miniworld import eval_name, generate_miniworld
    from l2world.train import trainer
    from l2world.train.encode import encode_dataset
    from l2world.train.transfer import PRESETS, TransferConfig, run_transfer
    from l2world.runs import load_run
    from l2world.train.vae import train_vae
    from l2world.train.vae_config import PRESETS as VAE_PRESETS
    from l2world.train.vae_config import VAETrainConfig
    frames = generate_maze("custom-e2-n9-l24-f96", tmp_path / "maze", progress=False)
    vae = train_vae(build(VAETrainConfig, VAE_PRESETS, ["tiny"], {"resolution": 32,
                                                                  "max_steps": 2}),
                    frames, tmp_path / "maze-vae", progress=False)
    maze_run = trainer.train(tiny_config("l2world-image", ("maze-tiny",), max_steps=2),
                             encode_dataset(vae, frames, tmp_path / "maze-lat", progress=False),
                             tmp_path / "maze-run", progress=False)
    name = "mw-e2-l12-f48"
    mw = generate_miniworld(name, tmp_path / "mw", progress=False)
    unseen = generate_miniworld(eval_name(name, "unseen"), tmp_path / "mw-unseen",
                                progress=False)
    cfg = build(TransferConfig, PRESETS, ["tiny"])
    out = tmp_path / "study"
    summary = json.loads(run_transfer(cfg, maze_run, mw, [unseen], out,
                                      progress=False).read_text())
    runs = {r["run"].rsplit("/", 1)[1]: r for r in summary["runs"]}
    assert set(runs) == {"pretrained-f050", "scratch-f050", "pretrained-f100", "scratch-f100"}
    assert runs["pretrained-f050"]["n_trajectories"] == 2 == len(ShardedDataset(out / "data/f050"))
    model, meta = load_run(out / "runs/pretrained-f050")
    assert meta["run"]["optim"]["init_from"] == str(maze_run.resolve())
    assert meta["spec"]["n_actions"] == 3 and model.act_enc.weight.shape[0] == 3
    assert meta["spec"]["extra"]["vae"]["path"].startswith(str(out / "vae"))
    assert load_run(out / "runs/scratch-f050")[1]["run"]["optim"]["init_from"] == ""
    rows = {(r["model"], r["dataset"]) for r in summary["summary"]["runs"]}
    assert rows == {(m, "eval-unseen-mw-e2-l12") for m in runs}
    paired = {r["fraction"]: r for r in summary["summary"]["paired"]}
    one = {(r["model"], r["dataset"]): r for r in summary["summary"]["runs"]}
    assert set(paired) == {"f050", "f100"}
    ds = "eval-unseen-mw-e2-l12"
    assert paired["f100"]["late"] == pytest.approx(
        one["pretrained-f100", ds]["late"] - one["scratch-f100", ds]["late"], abs=2e-3)
    md = (out / "report/report.md").read_text()
    assert all(f"| {m} |" in md for m in runs) and "| pretrained-f100 |" in (
        out / "transfer.md").read_text()
    from PIL import Image
    assert Image.open(out / "transfer.png").size[0] > 500  # the headline figure, readable

    def no_training(*a, **k):
        raise AssertionError("a finished stage was redone")

    monkeypatch.setattr(trainer, "train", no_training)
    monkeypatch.setattr("l2world.train.vae.train_vae", no_training)
    monkeypatch.setattr("l2world.eval.evaluate.evaluate", no_training)
    monkeypatch.setattr("l2world.report.report.report", no_training)  # the summary too
    run_transfer(cfg, maze_run, mw, [unseen], out, progress=False)
