import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from helpers import tiny_config, tiny_dataset
from l2world.eval.evaluate import load_run
from l2world.train.trainer import RunError, lr_at, train


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("data"))


def _params(run):
    model, _ = load_run(run)
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_train_writes_run_and_loss_falls(data, tmp_path):
    cfg = tiny_config(max_steps=40, lr=3e-3, warmup_steps=5, log_every=5, ckpt_every=20)
    run = train(cfg, data, tmp_path / "run", progress=False)
    rows = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(5, 41, 5))
    assert rows[-1]["loss"] < 0.5 * rows[0]["loss"]
    meta = json.loads((run / "config.json").read_text())
    assert meta["train"]["max_steps"] == 40 and meta["dataset"]["name"] == "4-envs"
    assert (run / "train_envs.json").exists() and list((run / "tb").iterdir())


@pytest.mark.slow
def test_killed_run_resumes_to_the_same_weights(data, tmp_path):
    """SIGINT mid-run checkpoints and exits; the same command resumes; the result equals an
    uninterrupted run bit for bit (model, optimizer, schedule, data order, RNG)."""
    args = ["train", "--dataset", str(data), "--preset", "cartpole", "tiny", "--no-progress",
            "--set", "max_steps=400", "ckpt_every=1000", "log_every=1", "threads=1"]
    full = tmp_path / "full"
    subprocess.run([sys.executable, "-m", "l2world.cli", *args, "--out", str(full)], check=True)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "l2world.cli", *args, "--out", str(killed)])
    log = killed / "metrics.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and (not log.exists() or len(log.read_text().splitlines()) < 5):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 130
    step = torch.load(killed / "ckpt.pt", weights_only=False)["step"]
    assert 5 <= step < 400
    subprocess.run([sys.executable, "-m", "l2world.cli", *args, "--out", str(killed)], check=True)
    a, b = _params(full), _params(killed)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    steps = [json.loads(l)["step"] for l in log.read_text().splitlines()]
    assert steps == list(range(1, 401))


def test_rerun_same_command_is_a_noop_and_different_config_is_refused(data, tmp_path):
    cfg = tiny_config(max_steps=3)
    run = train(cfg, data, tmp_path / "run", progress=False)
    before = (run / "ckpt.pt").read_bytes()
    train(cfg, data, run, progress=False)
    assert (run / "ckpt.pt").read_bytes() == before
    with pytest.raises(RunError, match="different config.*d_model"):
        train(tiny_config(max_steps=3, d_model=32), data, run, progress=False)
    assert (run / "ckpt.pt").read_bytes() == before
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "x.txt").write_text("keep")
    with pytest.raises(RunError, match="not empty"):
        train(cfg, data, tmp_path / "mine", progress=False)


def test_checkpoint_from_another_config_is_refused(data, tmp_path):
    run = train(tiny_config(max_steps=2), data, tmp_path / "a", progress=False)
    other = train(tiny_config(max_steps=2, n_slots=4), data, tmp_path / "b", progress=False)
    with pytest.raises(RunError, match="another model config"):
        load_run(run, checkpoint=other / "ckpt.pt")


def test_block_recurrence_carries_state_across_segments(data):
    """Segments with the carried (detached) state give the same loss as one whole window;
    the gradients differ only because backpropagation is truncated at the cuts."""
    from l2world.data.format import ShardedDataset
    from l2world.models.world_model import RawWorldModel
    from l2world.train.data import gather, to_tensors
    from l2world.train.trainer import _accumulate
    ds = ShardedDataset(data)
    b = to_tensors(gather(ds, np.arange(4), None, 200))
    torch.manual_seed(0)
    model = RawWorldModel(tiny_config().model_config())
    losses, grads = [], []
    for seg in (200, 50, 37):
        model.zero_grad()
        losses.append(_accumulate(model, model, b, seg))
        grads.append(torch.cat([p.grad.flatten() for p in model.parameters()]))
    assert losses[1] == pytest.approx(losses[0], rel=1e-5)
    assert losses[2] == pytest.approx(losses[0], rel=1e-5)
    assert not torch.equal(grads[0], grads[1])  # truncated BPTT: the cut changes gradients
    assert all(torch.isfinite(g).all() for g in grads)


def test_schedule_warms_up_then_decays_to_final():
    cfg = tiny_config(lr=1e-3, lr_final=1e-5, warmup_steps=10)
    assert lr_at(cfg, 0, 100) == pytest.approx(1e-4)
    assert lr_at(cfg, 9, 100) == pytest.approx(1e-3)
    assert lr_at(cfg, 100, 100) == pytest.approx(1e-5)
    assert lr_at(cfg, 50, 100) < lr_at(cfg, 20, 100)
