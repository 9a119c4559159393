import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from vae_helpers import frames_set  # noqa: E402

from l2world.cli import main  # noqa: E402
from l2world.config import build  # noqa: E402
from l2world.data.format import DatasetError, ShardedDataset  # noqa: E402
from l2world.data.spec import spec_of  # noqa: E402
from l2world.models.vae import VAEError, frames_to_input, load_vae  # noqa: E402
from l2world.train.encode import encode_dataset  # noqa: E402
from l2world.train.vae import VAERunError, train_vae  # noqa: E402
from l2world.train.vae_config import PRESETS, VAETrainConfig  # noqa: E402


def tiny(**kw) -> VAETrainConfig:
    return build(VAETrainConfig, PRESETS, ["tiny"], kw)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return frames_set(tmp_path_factory.mktemp("frames") / "set")


@pytest.fixture(scope="module")
def run(data, tmp_path_factory):
    return train_vae(tiny(), data, tmp_path_factory.mktemp("vae") / "run", progress=False)


def _rows(run: Path) -> list[dict]:
    return [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]


def test_training_improves_heldout_psnr_and_writes_the_run(run):
    evals = [r for r in _rows(run) if "eval_psnr" in r]
    assert [r["step"] for r in evals] == [0, 10, 20, 30]
    assert evals[-1]["eval_psnr"] > evals[0]["eval_psnr"] + 2  # dB over the untrained model
    summary = json.loads((run / "summary.json").read_text())
    assert summary["step"] == 30 and summary["eval_psnr"] == evals[-1]["eval_psnr"]
    from PIL import Image
    grid = Image.open(run / "recon.png")
    assert grid.size == (4 * 16 * 8, 2 * 16 * 8)  # 4 frames, originals over recons, x8


def test_heldout_trajectories_are_never_trained_on(data):
    from l2world.train.vae import FrameSource
    src = FrameSource(ShardedDataset(data), 0.2, 8, seed=0)
    assert set(src.holdout).isdisjoint(src.train) and len(src.holdout) == 1
    rng = np.random.default_rng(0)
    drawn = src.sample(rng, 64)
    held = {ShardedDataset(data).window(int(i))["frames"].tobytes() for i in src.holdout}
    assert drawn.shape == (64, 16, 16, 3)
    assert not any(f.tobytes() in held for f in drawn)  # whole trajectories are held out


def test_interrupted_run_resumes_to_the_same_weights(data, run, tmp_path):
    out = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):
        train_vae(tiny(), data, out, progress=False, stop_at=13)
    assert torch.load(out / "ckpt.pt", weights_only=False)["step"] == 13
    train_vae(tiny(), data, out, progress=False)
    a, _ = load_vae(run)
    b, _ = load_vae(out)
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k
    assert _rows(out) == [{**r, **{k: r2[k] for k in ("data_s", "step_s", "frames_per_s")
                                  if k in r}} for r, r2 in zip(_rows(run), _rows(out))]
    assert [r["step"] for r in _rows(out)] == [r["step"] for r in _rows(run)]  # no duplicates


def test_run_dir_refusals(data, run, tmp_path):
    with pytest.raises(VAERunError, match="different config"):
        train_vae(tiny(lr=1e-3), data, run, progress=False)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(VAERunError, match="not empty"):
        train_vae(tiny(), data, other, progress=False)
    with pytest.raises(VAERunError, match="resolution"):
        train_vae(tiny(resolution=32), data, tmp_path / "r32", progress=False)


def test_load_vae_info(run):
    vae, info = load_vae(run)
    assert not vae.training and next(vae.parameters()).device.type == "cpu"
    assert set(info) == {"path", "sha256", "config"} and len(info["sha256"]) == 64
    assert info["config"]["latent_dim"] == vae.cfg.latent_dim == 16
    assert load_vae(run / "ckpt.pt")[1] == info
    with pytest.raises(VAEError):
        load_vae(run / "missing")


def test_encode_store_means_equal_vae_encode(data, run, tmp_path):
    out = encode_dataset(run, data, tmp_path / "lat", batch_size=7, progress=False)
    store, src = ShardedDataset(out, kind="latent"), ShardedDataset(data)
    vae, info = load_vae(run)
    spec = spec_of(store.manifest)
    assert (spec.obs_kind, spec.obs_key, spec.obs_shape, spec.n_actions) == \
        ("latent", "latent_mean", (16,), 17)
    assert spec.extra["vae"] == info and spec.extra["std_key"] == "latent_std"
    assert spec.extra["source"]["resolution"] == 16
    assert store.manifest["split"] == "train"
    assert store.manifest["config"]["traj_len"] == 20
    assert (out / "tasks.json").read_bytes() == (data / "tasks.json").read_bytes()
    for i in range(len(src)):
        w, s = store.window(i), src.window(i)
        with torch.no_grad():
            mean, std = vae.encode(frames_to_input(torch.from_numpy(s["frames"])))
        np.testing.assert_allclose(w["latent_mean"], mean.numpy(), atol=1e-5)
        np.testing.assert_allclose(w["latent_std"], std.numpy(), atol=1e-5)
        for k in ("action", "reward", "env_index"):
            assert np.array_equal(w[k], s[k])
        assert "frames" not in w
    # the same command again: complete, nothing rewritten
    before = (out / "manifest.json").read_bytes()
    assert encode_dataset(run, data, out, progress=False) == out
    assert (out / "manifest.json").read_bytes() == before


def test_encode_hashes_the_source_once_and_not_at_all_when_complete(data, run, tmp_path,
                                                                   monkeypatch):
    """A rerun of a complete encode (every rerun of the demo) must not re-hash the frame set;
    a fresh encode hashes each source file once."""
    import l2world.data.verify as verify
    hashed = []
    real = verify.sha256_file
    monkeypatch.setattr(verify, "sha256_file", lambda path: hashed.append(path) or real(path))
    out = encode_dataset(run, data, tmp_path / "lat", progress=False)
    n_files = sum(len(e["files"]) for e in ShardedDataset(data).manifest["shards"])
    assert len(hashed) == len(set(hashed)) == n_files
    assert all(Path(p).is_relative_to(data) for p in hashed)
    hashed.clear()
    assert encode_dataset(run, data, out, progress=False) == out
    assert hashed == []


def test_encode_resumes_after_a_kill(data, run, tmp_path):
    out = encode_dataset(run, data, tmp_path / "full", progress=False)
    part = tmp_path / "part"
    encode_dataset(run, data, part, progress=False)
    (part / "manifest.json").unlink()  # as if killed after the shards, before the manifest
    import shutil
    shutil.rmtree(part / "shard-00001")
    encode_dataset(run, data, part, progress=False)
    for name in ("shard-00000", "shard-00001"):
        assert (json.loads((part / name / "checksums.json").read_text())
                == json.loads((out / name / "checksums.json").read_text()))


def test_encode_refusals(data, run, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "x.npy").write_bytes(b"")
    with pytest.raises(DatasetError, match="not empty"):
        encode_dataset(run, data, other, progress=False)
    store = encode_dataset(run, data, tmp_path / "lat", progress=False)
    data2 = frames_set(tmp_path / "set2", seed=1)
    with pytest.raises(DatasetError, match="different dataset"):
        encode_dataset(run, data2, store, progress=False)
    data32 = frames_set(tmp_path / "set32", res=32, n_traj=2, traj_len=3)
    with pytest.raises(DatasetError, match="16x16x3"):
        encode_dataset(run, data32, tmp_path / "lat32", progress=False)


def test_encode_refuses_an_unfinished_run(data, tmp_path):
    with pytest.raises(KeyboardInterrupt):
        train_vae(tiny(), data, tmp_path / "half", progress=False, stop_at=5)
    with pytest.raises(VAEError, match="not finished"):
        encode_dataset(tmp_path / "half", data, tmp_path / "lat", progress=False)


def test_cli_train_vae_and_encode(data, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train-vae", "--dataset", str(data), "--out", str(run), "--preset", "tiny",
                 "--max-steps", "4", "--no-progress"]) == 0
    assert main(["encode", "--vae", str(run), "--dataset", str(data), "--out",
                 str(tmp_path / "lat"), "--no-progress"]) == 0
    assert ShardedDataset(tmp_path / "lat", kind="latent").n_trajectories == 6
    assert main(["train-vae", "--dataset", str(data), "--out", str(tmp_path / "r2"),
                 "--preset", "tiny", "--set", "kl_weight=-1", "--no-progress"]) == 2
    assert "kl_weight" in capsys.readouterr().err


def test_nan_loss_stops_the_run_naming_the_step(data, tmp_path):
    with pytest.raises(VAERunError, match="at step 2 is not finite.*lower lr"):
        train_vae(tiny(lr=float("inf")), data, tmp_path / "nan", progress=False)
    assert not (tmp_path / "nan/ckpt.pt").exists()  # no checkpoint of diverged weights
