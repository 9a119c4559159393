"""The training loader: windows read only their steps, workers give the batches of
``make(step)``, and workers are shut down and reaped on exit, error and Ctrl-C."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from l2world.data import format as fmt
from l2world.data.format import FORMAT, DatasetError, ShardedDataset, write_shard
from l2world.errors import L2WorldError
from l2world.data.batches import gather, to_tensors
from l2world.train.data import BatchLoader

T_LONG = 10_000


def _set(root: Path, n_traj: int = 12, traj_len: int = 50, per_shard: int = 5) -> Path:
    """A small dataset: uint8 frames [N, T, 4, 4, 3] (value = (trajectory + step) % 251),
    actions, a per-trajectory id, ``per_shard`` trajectories per shard."""
    root.mkdir(parents=True)
    shards = []
    for k, a in enumerate(range(0, n_traj, per_shard)):
        ids = np.arange(a, min(a + per_shard, n_traj))
        t = np.arange(traj_len)
        frames = ((ids[:, None] + t[None]) % 251).astype(np.uint8)
        shards.append(write_shard(root, k, {
            "frames": np.broadcast_to(frames[..., None, None, None], (*frames.shape, 4, 4, 3)),
            "action": (frames % 17).astype(np.uint8), "traj": ids.astype(np.int64)}))
    (root / "manifest.json").write_text(json.dumps({"format": FORMAT, "kind": "test",
                                                    "shards": shards}))
    return root


class _Spy:
    """A shard array that counts the bytes every read hands out."""

    def __init__(self, arr, log):
        self.arr, self.log = arr, log
        self.ndim, self.shape, self.dtype = arr.ndim, arr.shape, arr.dtype

    def __getitem__(self, index):
        out = np.asarray(self.arr[index])
        self.log.append(out.nbytes)
        return out


def test_a_window_of_a_long_trajectory_reads_only_its_frames(tmp_path, monkeypatch):
    root = _set(tmp_path / "d", n_traj=2, traj_len=T_LONG, per_shard=2)
    log = []
    real = fmt.open_npy
    monkeypatch.setattr(fmt, "open_npy", lambda path, meta: _Spy(real(path, meta), log))
    ds = ShardedDataset(root)
    L = 64
    b = gather(ds, np.array([1, 0]), np.array([9_000, 123]), L, ["frames", "traj"])
    frame = 4 * 4 * 3
    assert b["frames"].shape == (2, L, 4, 4, 3) and b["frames"].dtype == np.uint8
    assert b["frames"][0, :, 0, 0, 0].tolist() == [(1 + t) % 251 for t in range(9_000, 9_064)]
    assert sum(log) == 2 * L * frame + 2 * 8  # two windows of L frames, two int64 ids
    assert max(log) == L * frame  # never a whole trajectory (10,000 frames)


@pytest.fixture
def small(tmp_path):
    return ShardedDataset(_set(tmp_path / "d"))


def test_batches_are_a_function_of_seed_and_step(small):
    a = BatchLoader(small, ["frames", "action", "traj"], 4, 8, 50, seed=3)
    b = BatchLoader(small, ["frames", "action", "traj"], 4, 8, 50, seed=3)
    for step in (0, 5, 2):
        x, y = a.make(step), b.make(step)
        assert all(np.array_equal(x[k], y[k]) for k in x)
    c = BatchLoader(small, ["traj"], 4, 8, 50, seed=4)
    assert not np.array_equal(a.make(0)["traj"], c.make(0)["traj"])
    # an epoch is a permutation: 12 trajectories, batches of 4
    seen = np.concatenate([a.make(s)["traj"] for s in range(3)])
    assert sorted(seen.tolist()) == list(range(12))


def test_a_rank_reads_its_block_of_the_global_batch(small, monkeypatch):
    """Rank r of 2 gets rows [2r, 2r + 2) of the global batch of 4 (trajectories and window
    starts), and reads only those rows."""
    import l2world.train.data as td
    keys = ["frames", "traj"]
    full = BatchLoader(small, keys, 4, 8, 50, seed=3)
    read = []
    orig = td.gather
    monkeypatch.setattr(td, "gather",
                        lambda ds, idx, *a: read.append(len(idx)) or orig(ds, idx, *a))
    for rank in (0, 1):
        part = BatchLoader(small, keys, 4, 8, 50, seed=3, rank=rank, world=2)
        for step in (0, 4):
            want, got = full.make(step), part.make(step)
            assert all(np.array_equal(got[k], want[k][2 * rank:2 * rank + 2]) for k in keys)
    assert read == [4, 2, 4, 2] * 2
    with pytest.raises(L2WorldError, match="must divide"):
        BatchLoader(small, keys, 5, 8, 50, seed=3, rank=0, world=2)


def _gone(pid: int) -> bool:
    """The process has exited and been reaped (no zombie left)."""
    return not os.path.exists(f"/proc/{pid}")  # a zombie keeps its /proc entry


def test_workers_give_identical_batches_and_are_reaped(small):
    omp = os.environ.get("OMP_NUM_THREADS")
    keys = ["frames", "action", "traj"]
    ref = BatchLoader(small, keys, 4, 8, 50, seed=1)
    with BatchLoader(small, keys, 4, 8, 50, seed=1, workers=2, prefetch=2) as par:
        for step in [0, 1, 2, 3, 7, 8, 2, 30]:  # in order, a jump, back (a resume), far
            got, wait = par.get(step)
            want = ref.make(step)
            assert wait >= 0 and set(got) == set(want)
            for k in want:
                assert got[k].dtype == want[k].dtype and np.array_equal(got[k], want[k]), k
        pids = par.worker_pids
        assert len(pids) == 2
        for pid in pids:  # one BLAS/OpenMP thread in every worker
            env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            assert b"OMP_NUM_THREADS=1" in env and b"OPENBLAS_NUM_THREADS=1" in env
    assert all(_gone(pid) for pid in pids)
    assert os.environ.get("OMP_NUM_THREADS") == omp  # the trainer's own setting is restored


def test_a_worker_error_is_raised_and_workers_are_reaped(tmp_path):
    root = _set(tmp_path / "d")
    ds = ShardedDataset(root)
    (root / "shard-00001" / "frames.npy").write_bytes(b"junk")
    with pytest.raises(DatasetError, match="shard-00001/frames.npy"):
        with BatchLoader(ds, ["frames"], 12, 8, 50, seed=0, workers=1) as loader:
            loader.get(0)
    assert loader.worker_pids == []


def test_exception_in_the_training_loop_reaps_workers(small):
    with pytest.raises(ZeroDivisionError):
        with BatchLoader(small, ["traj"], 4, 8, 50, seed=0, workers=2) as loader:
            loader.get(0)
            pids = loader.worker_pids
            1 / 0
    assert all(_gone(pid) for pid in pids)


def test_ctrl_c_shuts_workers_down(tmp_path):
    root = _set(tmp_path / "d")
    script = textwrap.dedent(f"""
        import os, signal, sys
        # as in a terminal, whatever disposition the test runner passed down through exec
        signal.signal(signal.SIGINT, signal.default_int_handler)
        from l2world.data.format import ShardedDataset
        from l2world.train.data import BatchLoader
        ds = ShardedDataset({str(root)!r})
        try:
            with BatchLoader(ds, ["frames"], 4, 8, 50, seed=0, workers=2) as loader:
                loader.get(0)
                print(" ".join(map(str, loader.worker_pids)), flush=True)
                os.killpg(os.getpgid(0), signal.SIGINT)  # Ctrl-C reaches the whole group
                while True:
                    loader.get(1)
        except KeyboardInterrupt:
            sys.exit(130)
    """)
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=120, start_new_session=True)
    assert p.returncode == 130, p.stderr
    pids = [int(x) for x in p.stdout.split()]
    assert len(pids) == 2 and all(_gone(pid) for pid in pids)


def test_to_tensors_keeps_uint8(small):
    b = to_tensors(BatchLoader(small, ["frames", "traj"], 4, 8, 50, seed=0).make(0))
    assert str(b["frames"].dtype) == "torch.uint8" and tuple(b["frames"].shape) == (4, 8, 4, 4, 3)


def test_a_nan_read_is_named(tmp_path):
    root = tmp_path / "d"
    root.mkdir()
    obs = np.zeros((2, 30, 3), np.float32)
    obs[1, 20, 2] = np.nan
    shards = [write_shard(root, 0, {"obs": obs})]
    (root / "manifest.json").write_text(json.dumps({"format": FORMAT, "kind": "test",
                                                    "shards": shards}))
    ds = ShardedDataset(root)
    assert gather(ds, np.array([1]), np.array([0]), 20, ["obs"])["obs"].shape == (1, 20, 3)
    with pytest.raises(DatasetError, match="shard-00000/obs.npy: contains NaN"):
        gather(ds, np.array([0, 1]), np.array([0, 10]), 20, ["obs"])
    with pytest.raises(DatasetError, match="shard-00000/obs.npy: contains NaN"):
        ds.window(1)
