import json
import shutil

import numpy as np
import pytest

from l2world.data import cartpole
from l2world.data.format import DatasetError, ShardedDataset, sha256_file
from l2world.data.generate import generate_cartpole, load_env_table
from l2world.data.spec import cartpole_spec, spec_of
from l2world.data.verify import verify_dataset
from l2world.envs.cartpole.vector import VectorCartPole

SCALE = 1 / 2000  # 4-envs: 16 trajectories per env


def _gen(tmp_path, name="4-envs", scale=SCALE, **kw):
    kw.setdefault("shard_traj", 16)
    return generate_cartpole(name, tmp_path / name, scale, progress=False, **kw)


def _bytes(root):
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*.npy"))}


def test_counts_schema_and_round_trip(tmp_path):
    root = _gen(tmp_path)
    ds = ShardedDataset(root, kind="cartpole")
    m = ds.manifest
    assert m["config"]["n_trajectories"] == 64 == len(ds)
    assert len(m["shards"]) == 4
    w = ds.window(17)
    assert w["obs"].shape == (200, 4) and w["obs"].dtype == np.float32
    assert w["action"].dtype == np.uint8 and set(np.unique(w["action"])) <= {0, 1}
    assert w["reset"][0] and w["reset"].dtype == bool
    # a reset follows every termination and only a termination
    assert np.array_equal(w["reset"][1:], w["terminated"][:-1])
    assert w["env_index"] == 17 % 4
    assert 0.3 <= w["noise"] <= 0.7
    ids, params = load_env_table(root)
    assert w["env_id"] == ids[w["env_index"]]
    assert np.array_equal(w["params"], params[w["env_index"]])
    part = ds.window(17, start=50, length=10)
    assert np.array_equal(part["obs"], w["obs"][50:60])


def test_successor_states_follow_the_dynamics(tmp_path):
    root = _gen(tmp_path)
    w = ShardedDataset(root).window(3)
    env = VectorCartPole(w["params"][None])
    ok = ~w["terminated"][:-1]
    t = np.nonzero(ok)[0][:50]
    for i in t:
        env.set_state(w["obs"][i][None].astype(np.float64))
        nxt, _, _ = env.step(w["action"][i:i + 1].astype(np.int64))
        np.testing.assert_allclose(nxt[0], w["obs"][i + 1], rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_deterministic_whatever_the_worker_count(tmp_path):
    a = _gen(tmp_path / "a", workers=1)
    b = _gen(tmp_path / "b", workers=2)
    assert _bytes(a) == _bytes(b)
    c = _gen(tmp_path / "c", seed=1)
    assert _bytes(a) != _bytes(c)


@pytest.mark.slow
def test_resume_keeps_finished_shards_and_redoes_partial(tmp_path):
    full = _gen(tmp_path / "full")
    root = _gen(tmp_path / "killed")
    (root / "manifest.json").unlink()  # as if killed before the end
    shutil.rmtree(root / "shard-00002")  # a shard that never finished...
    partial = root / "shard-00003.tmp999"  # ...and one that was being written
    partial.mkdir()
    (partial / "obs.npy").write_bytes(b"junk")
    mtime = (root / "shard-00000" / "obs.npy").stat().st_mtime_ns
    _gen(tmp_path / "killed")
    assert (root / "shard-00000" / "obs.npy").stat().st_mtime_ns == mtime
    assert not partial.exists()
    assert _bytes(root) == _bytes(full)
    ShardedDataset(root)


def test_refuses_a_different_dataset_in_the_same_dir(tmp_path):
    _gen(tmp_path)
    with pytest.raises(DatasetError, match="different dataset"):
        generate_cartpole("4-envs", tmp_path / "4-envs", scale=SCALE * 2, shard_traj=16,
                          progress=False)
    with pytest.raises(DatasetError, match="different dataset"):
        generate_cartpole("16-envs", tmp_path / "4-envs", scale=SCALE, shard_traj=16,
                          progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        generate_cartpole("4-envs", tmp_path / "other", progress=False)
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_unknown_name_lists_valid_ones():
    with pytest.raises(DatasetError, match="valid: 1-env, 4-envs"):
        cartpole.get_spec("5-envs")


def test_corrupt_truncated_and_nan_shards_are_named(tmp_path):
    root = _gen(tmp_path)
    f = root / "shard-00001" / "obs.npy"
    data = bytearray(f.read_bytes())
    data[-5] ^= 0xFF
    f.write_bytes(bytes(data))
    ShardedDataset(root).window(17)  # same size and header: only verify can tell
    with pytest.raises(DatasetError, match="shard-00001/obs.npy: checksum mismatch"):
        verify_dataset(root, progress=False)
    f.write_bytes(bytes(data[:1000]))
    with pytest.raises(DatasetError, match="shard-00001/obs.npy"):
        ShardedDataset(root).window(17)  # trajectory 17 lives in shard 1 (16 per shard)
    # NaN written consistently (checksum updated) is still caught
    root2 = _gen(tmp_path / "n")
    g = root2 / "shard-00000" / "reward.npy"
    arr = np.load(g)
    arr[0, 0] = np.nan
    np.save(g, arr)
    m = json.loads((root2 / "manifest.json").read_text())
    m["shards"][0]["files"]["reward"]["sha256"] = sha256_file(g)
    (root2 / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="reward.npy: contains NaN"):
        verify_dataset(root2, progress=False)


@pytest.mark.slow
def test_same_trajectories_whatever_the_shard_size(tmp_path):
    a = ShardedDataset(_gen(tmp_path / "a", shard_traj=16))
    b = ShardedDataset(_gen(tmp_path / "b", shard_traj=5))
    assert len(a.shards) == 4 and len(b.shards) == 13
    for key in a.keys:
        np.testing.assert_array_equal(a.column(key), b.column(key), err_msg=key)


def test_manifest_holds_the_spec(tmp_path):
    m = ShardedDataset(_gen(tmp_path)).manifest
    assert m["spec"] == json.loads(json.dumps(cartpole_spec().to_dict()))
    assert spec_of(m) == cartpole_spec() and spec_of(m).step_keys == (
        "obs", "action", "reset", "terminated")


def test_scale_never_below_one_per_env_and_paper_counts():
    spec = cartpole.get_spec("8k-envs-scope12")
    assert spec.n_traj_per_env(1 / 16) == 1
    assert spec.n_traj_per_env(1.0) * spec.n_envs * cartpole.TRAJ_LEN == 25_600_000
    for name in ("1-env", "4-envs", "16-envs", "8k-envs-scope1"):
        s = cartpole.get_spec(name)
        assert s.n_traj_per_env(1.0) * s.n_envs * 200 == 25_600_000


def test_seen_and_unseen_env_sets(tmp_path):
    seen = cartpole.env_ids(cartpole.env_table(cartpole.get_spec("eval-seen-4envs"), 0))
    train = cartpole.env_ids(cartpole.env_table(cartpole.get_spec("4-envs"), 0))
    assert np.array_equal(seen, train)
    root = _gen(tmp_path, "eval-scope2", scale=1 / 4, shard_traj=64)
    m = ShardedDataset(root).manifest
    assert m["env_overlap_with_training_sets"] == {
        "1-env": 0, "4-envs": 0, "16-envs": 0, "8k-envs-scope1": 0, "8k-envs-scope12": 0}
    _, params = load_env_table(root)
    from l2world.envs.cartpole.scopes import in_scope
    assert in_scope(params, "scope2").all() and not in_scope(params, "scope1").any()
