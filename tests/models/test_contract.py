"""The world-model contract: every registered model goes through train -> checkpoint ->
interrupt and resume (bit-identical to an uninterrupted run) -> evaluate -> report on the
tiniest data, through the same trainer, evaluator and report (which never name a model class).
The data a model runs on follows from its own ``check_spec``: a new model needs no edit here,
it is done when this test passes (tests/models/test_toy_model.py adds one from one file)."""

import os
import signal

import pytest
import torch

from helpers import tiny_config, tiny_dataset
from l2world.config import build
from l2world.data.maze import generate_maze
from l2world.data.spec import DataSpec, cartpole_spec
from l2world.eval.evaluate import evaluate
from l2world.eval.results import read_results
from l2world.models.base import (DEFAULT_MODEL, ModelError, WorldModel, default_model_for,
                                 get_model, model_names)
from l2world.report.report import report
from l2world.train.encode import encode_dataset
from l2world.runs import load_run
from l2world.train.trainer import train
from l2world.train.vae import train_vae
from l2world.train.vae_config import PRESETS as VAE_PRESETS
from l2world.train.vae_config import VAETrainConfig


def _raw(root):
    train_set = tiny_dataset(root)
    return {"train": train_set, "eval": tiny_dataset(root, "eval-seen-4envs", scale=1 / 256),
                    "presets": ("cartpole", "tiny"), "metric": "mse"}


def _image(root):
    name = "custom-e2-n9-l24-f96"
    frames = generate_maze(name, root / "maze", progress=False)
    evalset = generate_maze("eval-seen-custom-e2-n9-l24", root / "maze-eval", progress=False)
    vcfg = build(VAETrainConfig, VAE_PRESETS, ["tiny"], {"resolution": 32, "max_steps": 4})
    vae = train_vae(vcfg, frames, root / "vae", progress=False)
    latents = encode_dataset(vae, frames, root / "latents", progress=False)
    return {"train": latents, "eval": evalset, "presets": ("maze-tiny",), "metric": "psnr"}


# The contract's data, each with a spec of its kind: a model runs on each whose spec its
# check_spec accepts for training (the baselines on both, docs/baselines.md)
SPECS = {_raw: cartpole_spec(),
         _image: DataSpec("latent", "latent_mean", (8,), "float32", 17, extra={"vae": {}})}
# a model with several recipes runs on shorter windows in two segments (its loss carries the
# state from segment to segment)
WINDOWS = {_raw: dict(seq_len=40, segment_len=20), _image: dict(segment_len=12)}


def recipes_of(model: type[WorldModel]) -> list:
    """The contract's data builders whose data ``model`` trains on."""
    out = []
    for recipe, spec in SPECS.items():
        try:
            model.check_spec(spec, "train")
        except ModelError:
            continue
        out.append(recipe)
    return out


def contract_cases(model: type[WorldModel]) -> list:
    """pytest params (name, recipe, window) of ``model``; the image data of a model that runs
    on both kinds is slow."""
    recipes = recipes_of(model)
    return [pytest.param(model.name, recipe, WINDOWS[recipe] if len(recipes) > 1 else {},
                         id=model.name if len(recipes) == 1
                         else f"{model.name}-{recipe.__name__[1:]}",
                         marks=[pytest.mark.slow] if len(recipes) > 1 and recipe is _image
                         else [])
            for recipe in recipes]


CASES = [case for name in model_names() for case in contract_cases(get_model(name))]


def test_every_registered_model_trains_on_some_contract_data():
    assert all(recipes_of(get_model(name)) for name in model_names()), \
        "a model must train on raw vectors or a latent store (or add its data to SPECS)"


@pytest.mark.parametrize("name, recipe, window", CASES)
def test_contract(name, recipe, window, tmp_path):
    check_contract(name, recipe, window, tmp_path)


def check_contract(name, recipe, window, tmp_path):
    """train -> interrupt, resume (bit-identical) -> evaluate -> report for model ``name``."""
    data = recipe(tmp_path)
    from l2world.data.format import ShardedDataset
    from l2world.data.spec import spec_of
    if name in DEFAULT_MODEL.values():  # the baselines are no data kind's default
        assert default_model_for(spec_of(ShardedDataset(data["train"]).manifest)) == name
    cfg = tiny_config(name, data["presets"], max_steps=6, ckpt_every=3, log_every=1, threads=1,
                      **window)
    full = train(cfg, data["train"], tmp_path / "full", progress=False)

    def interrupt(step):
        if step == 2:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(KeyboardInterrupt):
        train(cfg, data["train"], tmp_path / "cut", progress=False, on_step=interrupt)
    cut = train(cfg, data["train"], tmp_path / "cut", progress=False)
    (a, meta), (b, _) = load_run(full), load_run(cut)
    assert meta["run"]["model_name"] == name and meta["checkpoint"]["step"] == 6
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        torch.testing.assert_close(x, y, rtol=0, atol=0, msg=k)
    path = evaluate(cut, data["eval"], tmp_path / "res", batch_size=8, progress=False,
                    restarts=(1,), restart_t_min=2, restart_stride=5)
    res = read_results([path])
    metrics = set(res["metric"].tolist())
    assert data["metric"] in metrics and f"{data['metric']}@w1" in metrics
    assert (res["model"] == "cut").all()
    md = report([tmp_path / "res"], tmp_path / "report").read_text()
    assert "| cut |" in md and (tmp_path / "report/error_vs_context.png").exists()
    if data["metric"] == "psnr":  # image reports carry their reference lines
        assert "Reference: copy last frame" in md and "Reference: model at T=1" in md


def test_a_model_refuses_data_it_cannot_use(tmp_path):
    raw = tiny_dataset(tmp_path)
    with pytest.raises(ModelError, match="latent store"):
        train(tiny_config("l2world-image", ("maze-tiny",), max_steps=1), raw, tmp_path / "r",
              progress=False)
    with pytest.raises(ModelError, match="raw vector"):
        get_model("l2world-raw").check_spec(DataSpec("image", "frames", (32, 32, 3), "uint8", 17),
                                            "train")
    with pytest.raises(ModelError, match="unknown model 'nope'"):
        get_model("nope")


@pytest.mark.slow
def test_fine_tune_with_another_vae_swapped_in(tmp_path):
    """The transfer recipe: a model trained on one VAE's latents initialises a model on another
    VAE's latents; the transition weights are copied, the new VAE is kept."""
    from l2world.runs import build_model
    from l2world.train.run import init_from
    from l2world.data.format import ShardedDataset
    from l2world.data.spec import spec_of
    a = _image(tmp_path / "a")
    vcfg = build(VAETrainConfig, VAE_PRESETS, ["tiny"], {"resolution": 32, "max_steps": 2,
                                                          "seed": 5})
    vae2 = train_vae(vcfg, tmp_path / "a/maze", tmp_path / "vae2", progress=False)
    lat2 = encode_dataset(vae2, tmp_path / "a/maze", tmp_path / "lat2", progress=False)
    cfg = tiny_config("l2world-image", ("maze-tiny",), max_steps=3)
    src = train(cfg, a["train"], tmp_path / "src", progress=False)
    model = build_model(cfg, spec_of(ShardedDataset(lat2).manifest))
    model.prepare()
    vae_before = {k: v.clone() for k, v in model.state_dict().items() if k.startswith("vae.")}
    info = init_from(model, src)
    trained, _ = load_run(src)
    mine, theirs = model.state_dict(), trained.state_dict()
    assert info["loaded"] and not info["skipped"]
    for k in info["loaded"]:
        assert torch.equal(mine[k], theirs[k])
    assert all(torch.equal(mine[k], v) for k, v in vae_before.items())
    assert any(not torch.equal(mine[k], theirs[k]) for k in vae_before)
    run = train(tiny_config("l2world-image", ("maze-tiny",), max_steps=2, init_from=str(src)),
                lat2, tmp_path / "tuned", progress=False)
    assert load_run(run)[1]["run"]["optim"]["init_from"] == str(src)
