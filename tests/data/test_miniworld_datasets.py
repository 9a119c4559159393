"""MiniWorld datasets (data/miniworld): same bytes twice and for any shard size, resume after a
kill, disjoint seen/unseen eval sets, the spec and the behaviour's success rate in the manifest,
bad input refused with one line."""

import json
import shutil

import numpy as np
import pytest

from l2world.data.format import DatasetError, ShardedDataset
from l2world.data.spec import spec_of
from l2world.envs.miniworld import MiniWorldUnavailable, load_miniworld

try:
    load_miniworld()
except MiniWorldUnavailable as e:  # pragma: no cover - machines without EGL
    pytest.skip(str(e), allow_module_level=True)

from l2world.cli import main  # noqa: E402
from l2world.data.miniworld import eval_name, generate_miniworld, get_spec, train_name  # noqa: E402

NAME = "mw-e3-l16-f96"  # 3 envs x 2 trajectories of 16 steps


def _all(root):
    ds = ShardedDataset(root)
    return {k: np.concatenate([np.asarray(s.arrays[k]) for s in ds.shards]) for k in ds.keys}


@pytest.mark.slow
def test_same_bytes_twice_and_for_any_shard_size(tmp_path):
    a = generate_miniworld(NAME, tmp_path / "a", shard_frames=16, progress=False)
    b = generate_miniworld(NAME, tmp_path / "b", shard_frames=16, progress=False)
    c = generate_miniworld(NAME, tmp_path / "c", shard_frames=64, progress=False)
    ma, mb = (json.loads((p / "manifest.json").read_text()) for p in (a, b))
    assert ma["shards"] == mb["shards"] and len(ma["shards"]) == 6
    x, y = _all(a), _all(c)
    assert len(ShardedDataset(c).shards) == 2 and set(x) == set(y)
    for k in x:
        assert np.array_equal(x[k], y[k]), k
    assert x["frames"].shape == (6, 16, 32, 32, 3) and x["action"].max() < 3
    assert len(set(x["task_id"].tolist())) == 3 and not np.array_equal(x["frames"][0],
                                                                         x["frames"][3])


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_same_bytes(tmp_path):
    ref = json.loads((generate_miniworld(NAME, tmp_path / "ref", shard_frames=32,
                                         progress=False) / "manifest.json").read_text())
    root = generate_miniworld(NAME, tmp_path / "cut", shard_frames=32, progress=False)
    (root / "manifest.json").unlink()  # as if killed before the end
    shutil.rmtree(root / "shard-00001")
    shutil.copytree(root / "shard-00002", root / "shard-00001.tmp999")  # a half-written shard
    again = json.loads((generate_miniworld(NAME, root, shard_frames=32, progress=False)
                        / "manifest.json").read_text())
    assert again["shards"] == ref["shards"] and not list(root.glob("*.tmp*"))
    with pytest.raises(DatasetError, match="holds a different dataset"):
        generate_miniworld(NAME, root, resolution=64, progress=False)


@pytest.mark.slow
def test_manifest_spec_behaviour_and_eval_sets(tmp_path):
    train = generate_miniworld(NAME, tmp_path / "train", progress=False)
    seen = generate_miniworld(eval_name(NAME, "seen"), tmp_path / "seen", progress=False)
    unseen = generate_miniworld(eval_name(NAME, "unseen"), tmp_path / "unseen", progress=False)
    m = json.loads((train / "manifest.json").read_text())
    spec = spec_of(m)
    assert (spec.obs_kind, spec.obs_key, spec.obs_shape, spec.n_actions) == (
        "image", "frames", (32, 32, 3), 3)
    b = m["behaviour"]
    assert 0 <= b["success_rate"] <= 1 and b["goals_reached"] + b["goals_failed"] >= 0
    ids = {n: {t["task_id"] for t in json.loads((p / "tasks.json").read_text())["tasks"]}
           for n, p in (("train", train), ("seen", seen), ("unseen", unseen))}
    assert ids["seen"] == ids["train"] and not ids["unseen"] & ids["train"]
    um = json.loads((unseen / "manifest.json").read_text())
    assert um["split"] == "eval" and set(um["env_overlap_with_training_sets"].values()) == {0}
    assert len(ShardedDataset(unseen)) == 32 and len(ids["unseen"]) == 32


def test_names_and_bad_input(tmp_path, capsys):
    assert train_name(3, 16, 96) == NAME and get_spec(NAME).traj_per_env == 2
    assert eval_name(NAME, "unseen") == "eval-unseen-mw-e3-l16"
    with pytest.raises(DatasetError, match="not a miniworld training set"):
        eval_name("eval-unseen-mw-e3-l16", "seen")
    with pytest.raises(DatasetError, match="--resolution must be one of"):
        generate_miniworld(NAME, tmp_path / "x", resolution=48, progress=False)
    with pytest.raises(DatasetError, match="unknown miniworld dataset"):
        get_spec("mw-3")
    assert main(["generate", "miniworld", "--envs", "3", "--traj-len", "1", "--frames", "9",
                 "--out", str(tmp_path / "y"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "l2world generate: error: --traj-len must be >= 2, got 1"


@pytest.mark.slow  # ~3 s: a MiniWorld set through the CLI
def test_cli_generates_a_set(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["generate", "miniworld", "--envs", "2", "--traj-len", "8", "--frames", "16",
                 "--resolution", "64", "--out", str(out), "--no-progress"]) == 0
    ds = ShardedDataset(out, verify=True)
    assert ds.manifest["name"] == "mw-e2-l8-f16" and ds.manifest["config"]["resolution"] == 64
