import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from helpers import tiny_config, tiny_dataset
from l2world.config import ConfigError
from l2world.runs import RunError, load_run
from l2world.train.trainer import accumulate, lr_at, train


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("data"))


def _params(run):
    model, _ = load_run(run)
    return {k: v.clone() for k, v in model.state_dict().items()}


def _steps(run):
    return [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_train_writes_run_and_loss_falls(data, tmp_path):
    cfg = tiny_config(max_steps=40, lr=3e-3, warmup_steps=5, log_every=5, ckpt_every=20)
    run = train(cfg, data, tmp_path / "run", progress=False)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(5, 41, 5))
    assert rows[-1]["loss"] < 0.5 * rows[0]["loss"]
    assert all(0 <= r["data_s"] <= r["step_s"] for r in rows)
    meta = json.loads((run / "config.json").read_text())
    assert meta["run"]["optim"]["max_steps"] == 40 and meta["dataset"]["name"] == "4-envs"
    assert meta["run"]["model_name"] == "l2world-raw" and meta["spec"]["obs_kind"] == "raw"
    assert meta["dataset"]["seed"] == 0 and meta["run"]["optim"]["seed"] == 0  # every seed kept
    assert len(json.loads((run / "train_envs.json").read_text())["ids"]) == 4
    assert list((run / "tb").iterdir())


def test_interrupted_run_resumes_to_the_same_weights(data, tmp_path):
    """SIGINT at a known step checkpoints and stops; the same call resumes; the result equals
    an uninterrupted run bit for bit, and every step is logged once."""
    cfg = tiny_config(max_steps=30, ckpt_every=1000, log_every=1, threads=1)
    full = train(cfg, data, tmp_path / "full", progress=False)

    def interrupt(step):
        if step == 11:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(KeyboardInterrupt, match="stopped at step 11"):
        train(cfg, data, tmp_path / "killed", progress=False, on_step=interrupt)
    assert torch.load(tmp_path / "killed/ckpt.pt", weights_only=False)["step"] == 11
    train(cfg, data, tmp_path / "killed", progress=False)
    a, b = _params(full), _params(tmp_path / "killed")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    assert _steps(tmp_path / "killed") == list(range(1, 31))


@pytest.mark.slow
def test_kill_9_between_checkpoints_resumes_without_duplicate_rows(data, tmp_path):
    """kill -9 (no final checkpoint) after step 13 with checkpoints every 5 steps: the resumed
    run truncates the log to step 10 and rewrites 11..; the weights equal an uninterrupted run."""
    cfg = tiny_config(max_steps=20, ckpt_every=5, log_every=1, threads=1)
    full = train(cfg, data, tmp_path / "full", progress=False)
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(os.path.dirname(__file__) + '/..')!r})
        from helpers import tiny_config
        from l2world.train.trainer import train
        cfg = tiny_config(max_steps=20, ckpt_every=5, log_every=1, threads=1)
        def hook(step):
            if step == 13:
                os.kill(os.getpid(), signal.SIGKILL)
        train(cfg, {str(data)!r}, {str(tmp_path / 'killed')!r}, progress=False, on_step=hook)
    """)
    proc = subprocess.run([sys.executable, "-c", script])
    assert proc.returncode == -signal.SIGKILL
    assert _steps(tmp_path / "killed") == list(range(1, 14))
    assert torch.load(tmp_path / "killed/ckpt.pt", weights_only=False)["step"] == 10
    train(cfg, data, tmp_path / "killed", progress=False)
    assert _steps(tmp_path / "killed") == list(range(1, 21))
    a, b = _params(full), _params(tmp_path / "killed")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)


def test_rerun_same_command_is_a_noop_and_different_config_is_refused(data, tmp_path):
    cfg = tiny_config(max_steps=3)
    run = train(cfg, data, tmp_path / "run", progress=False)
    before = (run / "ckpt.pt").read_bytes()
    train(cfg, data, run, progress=False)
    assert (run / "ckpt.pt").read_bytes() == before
    with pytest.raises(RunError, match="different config.*model.d_model"):
        train(tiny_config(max_steps=3, d_model=32), data, run, progress=False)
    assert (run / "ckpt.pt").read_bytes() == before
    train(tiny_config(max_steps=3, threads=1, chunk_size=4), data, run, progress=False)  # runtime
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "x.txt").write_text("keep")
    with pytest.raises(RunError, match="not empty"):
        train(cfg, data, tmp_path / "mine", progress=False)


def test_checkpoint_from_another_config_is_refused(data, tmp_path):
    run = train(tiny_config(max_steps=2), data, tmp_path / "a", progress=False)
    other = train(tiny_config(max_steps=2, n_slots=4), data, tmp_path / "b", progress=False)
    with pytest.raises(RunError, match="another model config"):
        load_run(run, checkpoint=other / "ckpt.pt")


def test_snapshots_are_real_saves_at_their_step(data, tmp_path):
    run = train(tiny_config(max_steps=6, ckpt_every=6, keep_every=2), data, tmp_path / "r",
                progress=False)
    snaps = sorted((run / "snapshots").iterdir())
    assert [p.name for p in snaps] == [f"step-{s:07d}.pt" for s in (2, 4, 6)]
    steps = [torch.load(p, weights_only=False)["step"] for p in snaps]
    assert steps == [2, 4, 6]
    m2, _ = load_run(run, checkpoint=snaps[0])
    m6, _ = load_run(run)
    assert any(not torch.equal(a, b) for a, b in zip(m2.state_dict().values(),
                                                      m6.state_dict().values()))


def test_nan_loss_stops_the_run_naming_the_step(data, tmp_path):
    with pytest.raises(RunError, match="at step 2 is not finite"):
        train(tiny_config(max_steps=3, lr=float("inf")), data, tmp_path / "nan", progress=False)
    cfg = tiny_config(max_steps=4, lr=1e-3)
    run = train(cfg, data, tmp_path / "ok", progress=False)
    assert torch.load(run / "ckpt.pt", weights_only=False)["step"] == 4


def test_block_recurrence_carries_state_across_segments(data):
    """Segments with the carried (detached) state give the same loss as one whole window;
    the gradients differ only because backpropagation is truncated at the cuts."""
    from l2world.data.format import ShardedDataset
    from l2world.data.spec import spec_of
    from l2world.data.batches import gather, to_tensors
    from l2world.runs import build_model
    ds = ShardedDataset(data)
    b = to_tensors(gather(ds, np.arange(4), None, 200, ["obs", "action", "reset", "terminated"]))
    torch.manual_seed(0)
    model = build_model(tiny_config(), spec_of(ds.manifest))
    losses, grads = [], []
    for seg in (200, 50, 37):
        model.zero_grad()
        losses.append(accumulate(model, b, seg)[0])
        grads.append(torch.cat([p.grad.flatten() for p in model.parameters()]))
    assert losses[1] == pytest.approx(losses[0], rel=1e-5)
    assert losses[2] == pytest.approx(losses[0], rel=1e-5)
    assert not torch.equal(grads[0], grads[1])  # truncated BPTT: the cut changes gradients
    assert all(torch.isfinite(g).all() for g in grads)


def test_schedule_warms_up_then_decays_to_final():
    cfg = tiny_config(lr=1e-3, lr_final=1e-5, warmup_steps=10).optim
    assert lr_at(cfg, 0, 100) == pytest.approx(1e-4)
    assert lr_at(cfg, 9, 100) == pytest.approx(1e-3)
    assert lr_at(cfg, 100, 100) == pytest.approx(1e-5)
    assert lr_at(cfg, 50, 100) < lr_at(cfg, 20, 100)


@pytest.mark.parametrize("key,value,match", [
    ("batch_size", 0, "optim.batch_size must be >= 1"),
    ("seq_len", -3, "data.seq_len must be >= 0"),
    ("segment_len", 1, "segment_len must be 0 or >= 2"),
    ("n_heads", 3, "divisible"),
    ("nonsense", 1, "unknown key 'nonsense'"),
    ("lr", "fast", "cannot read 'fast'"),
])
def test_bad_config_values_are_refused_naming_the_key(key, value, match):
    with pytest.raises(ConfigError if key != "n_heads" else ValueError, match=match):
        tiny_config(**{key: value})


def test_seed_fixes_initialisation_and_batches(data, tmp_path):
    a = train(tiny_config(max_steps=2, seed=1), data, tmp_path / "a", progress=False)
    b = train(tiny_config(max_steps=2, seed=1), data, tmp_path / "b", progress=False)
    c = train(tiny_config(max_steps=2, seed=2), data, tmp_path / "c", progress=False)
    pa, pb, pc = _params(a), _params(b), _params(c)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    assert not all(torch.equal(pa[k], pc[k]) for k in pa)


def test_bf16_autocast_trains_and_auto_means_cuda_only(data, tmp_path):
    run = train(tiny_config(max_steps=4, autocast="bf16", log_every=1), data, tmp_path / "bf",
                progress=False)
    ref = train(tiny_config(max_steps=4, log_every=1), data, tmp_path / "fp", progress=False)
    bf = [json.loads(line)["loss"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    fp = [json.loads(line)["loss"] for line in (ref / "metrics.jsonl").read_text().splitlines()]
    assert bf != fp  # bf16 really ran (on CPU "auto" does not autocast)
    assert bf == pytest.approx(fp, rel=0.1)
    with pytest.raises(ConfigError, match="runtime.autocast"):
        tiny_config(autocast="fp8")


def test_checkpoint_carries_the_cuda_rng_state_where_cuda_trains(data, tmp_path, monkeypatch):
    """Image-model masks and NWM noise are drawn on the training device, so a CUDA resume is
    exact only if the checkpoint carries that device's generator (tests/gpu checks it for real);
    numpy's and python's global generators are carried too."""
    from l2world.train import loop
    ckpt = torch.load(train(tiny_config(max_steps=1), data, tmp_path / "r", progress=False)
                      / "ckpt.pt", weights_only=False)
    assert ckpt["cuda_rng"] is None and ckpt["torch_rng"].dtype == torch.uint8  # on a CPU
    assert ckpt["numpy_rng"][0] == "MT19937" and len(ckpt["python_rng"]) == 3  # every RNG
    fake, seen = torch.arange(8, dtype=torch.uint8), []
    monkeypatch.setattr(loop.torch.cuda, "get_rng_state", lambda device: fake)
    monkeypatch.setattr(loop.torch.cuda, "set_rng_state",
                        lambda state, device: seen.append((state, device)))
    cuda = torch.device("cuda", 1)
    states = loop.rng_states(cuda)
    assert states["cuda_rng"] is fake
    loop.restore_rng(states, cuda)
    assert seen == [(fake, cuda)]
    loop.restore_rng(states, torch.device("cpu"))  # a CPU resume leaves CUDA alone
    assert len(seen) == 1
