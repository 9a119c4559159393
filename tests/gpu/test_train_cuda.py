"""Training on CUDA: a bf16-autocast step of every registered world model changes its
parameters with a finite loss, and an interrupted run resumes bit-identical to an uninterrupted
one (the checkpoint carries the CUDA generator: image-model masks and NWM noise are drawn on the
device). Data and windows are test_contract's recipes (its first per model)."""

import json
import os
import signal
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))
from test_contract import WINDOWS, recipes_of  # noqa: E402

from helpers import tiny_config  # noqa: E402
from l2world.data.format import ShardedDataset  # noqa: E402
from l2world.data.spec import spec_of  # noqa: E402
from l2world.models.base import get_model, model_names  # noqa: E402
from l2world.runs import build_model, load_run  # noqa: E402
from l2world.train.trainer import train  # noqa: E402

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA device (torch.cuda.is_available() False)")]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """recipe -> its data (built once; the image recipe trains a VAE)."""
    cache = {}

    def get(recipe):
        if recipe not in cache:
            cache[recipe] = recipe(tmp_path_factory.mktemp(recipe.__name__))
        return cache[recipe]
    return get


def _config(name, data, recipe, **kw):
    window = WINDOWS[recipe] if len(recipes_of(get_model(name))) > 1 else {}
    return tiny_config(name, data["presets"], device="cuda", threads=1, **window, **kw)


@pytest.mark.parametrize("name", model_names())
def test_bf16_step_changes_parameters_with_a_finite_loss(name, datasets, tmp_path):
    recipe = recipes_of(get_model(name))[0]
    data = datasets(recipe)
    cfg = _config(name, data, recipe, autocast="bf16", max_steps=2, log_every=1)
    torch.manual_seed(cfg.optim.seed)  # the trainer's initialisation, rebuilt here
    init = build_model(cfg, spec_of(ShardedDataset(data["train"]).manifest))
    init.prepare()
    run = train(cfg, data["train"], tmp_path / "run", progress=False)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2]
    assert all(torch.isfinite(torch.tensor(r["loss"])) for r in rows), rows
    trained, _ = load_run(run)
    before, after = init.state_dict(), trained.state_dict()
    changed = [k for k, _ in trained.named_parameters() if not torch.equal(before[k], after[k])]
    assert changed, f"{name}: no parameter changed after 2 bf16 steps on CUDA"
    assert all(torch.isfinite(v).all() for v in after.values() if v.is_floating_point())


@pytest.mark.parametrize("name", model_names())
def test_interrupted_cuda_run_resumes_bit_identical(name, datasets, tmp_path):
    recipe = recipes_of(get_model(name))[0]
    data = datasets(recipe)
    cfg = _config(name, data, recipe, max_steps=6, ckpt_every=3, log_every=1)
    full = train(cfg, data["train"], tmp_path / "full", progress=False)
    again = train(cfg, data["train"], tmp_path / "again", progress=False)

    def interrupt(step):
        if step == 2:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(KeyboardInterrupt):
        train(cfg, data["train"], tmp_path / "cut", progress=False, on_step=interrupt)
    assert torch.load(tmp_path / "cut/ckpt.pt", weights_only=False)["cuda_rng"] is not None
    cut = train(cfg, data["train"], tmp_path / "cut", progress=False)
    a, b, c = (load_run(r)[0].state_dict() for r in (full, again, cut))
    for k in a:  # two uninterrupted runs first: a difference there is the kernels, not resume
        assert torch.equal(a[k], b[k]), f"{name}: {k} differs between two identical CUDA runs"
    for k in a:
        assert torch.equal(a[k], c[k]), f"{name}: {k} differs after resume on CUDA"
