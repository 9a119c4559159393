"""`generate maze --part I/N` + `l2world join`: the same bytes as one run."""

import json
import shutil

import numpy as np
import pytest

from l2world.cli import main
from l2world.data.format import DatasetError, ShardedDataset
from l2world.data.maze import generate_maze
from l2world.data.parts import RUN_FIELDS, join_parts, parse_part, part_range

# cpu-few-s at this scale: 4 trajectories x 100 steps, one per shard: 4 shards
TINY = {"scale": 0.004, "progress": False, "shard_frames": 100}


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    return generate_maze("cpu-few-s", tmp_path_factory.mktemp("one") / "d", **TINY)


def test_part_ranges_tile_the_shards():
    for s in (3, 4, 7):
        ranges = [part_range(s, (i, 3)) for i in (1, 2, 3)]
        assert [k for r in ranges for k in r] == list(range(s))
    with pytest.raises(DatasetError, match="only 2 shards"):
        part_range(2, (1, 3))
    for bad in ("0/3", "4/3", "1-3", "a/b"):
        with pytest.raises(DatasetError, match="--part"):
            parse_part(bad)


def _manifest(root) -> dict:
    m = json.loads((root / "manifest.json").read_text())
    return {k: v for k, v in m.items() if k not in RUN_FIELDS}


def test_three_parts_in_three_dirs_join_to_the_single_run(single, tmp_path):
    dirs = [generate_maze("cpu-few-s", tmp_path / f"p{i}", part=(i, 3), **TINY) for i in (1, 2, 3)]
    assert not (dirs[0] / "manifest.json").exists()
    with pytest.raises(DatasetError, match="give --out"):
        join_parts(dirs)
    out = join_parts(dirs[::-1], tmp_path / "joined")  # order of the arguments is irrelevant
    a, b = _files(single), _files(out)
    assert sorted(a) == sorted(b)
    differ = [k for k in a if a[k] != b[k]]
    assert differ == ["manifest.json"]  # only its run fields
    assert _manifest(single) == _manifest(out)
    assert (single / "manifest.json").read_text().count("\n") == (
        out / "manifest.json").read_text().count("\n")
    assert ShardedDataset(out).n_trajectories == 4


def test_parts_in_one_shared_dir_via_cli(single, tmp_path, capsys):
    root = tmp_path / "shared"
    for i in (3, 1, 2):  # as array tasks on a shared file system would, in any order
        generate_maze("cpu-few-s", root, part=(i, 3), **TINY)
    main(["join", str(root)])
    assert "dataset ready" in capsys.readouterr().out
    assert _manifest(root) == _manifest(single)
    assert not list(root.glob("part-*.json"))
    assert {k: v for k, v in _files(root).items() if k != "manifest.json"} == {
        k: v for k, v in _files(single).items() if k != "manifest.json"}


def test_join_refuses_missing_corrupt_or_foreign_parts(tmp_path):
    dirs = [generate_maze("cpu-few-s", tmp_path / f"p{i}", part=(i, 3), **TINY) for i in (1, 2, 3)]
    with pytest.raises(DatasetError, match=r"missing \[3\]"):
        join_parts(dirs[:2], tmp_path / "j1")
    other = generate_maze("cpu-few-s", tmp_path / "seed1", seed=1, part=(3, 3), **TINY)
    with pytest.raises(DatasetError, match="another request"):
        join_parts(dirs[:2] + [other], tmp_path / "j2")
    frames = next((dirs[2]).glob("shard-*/frames.npy"))
    arr = np.load(frames)
    arr.flat[7] ^= 1
    np.save(frames, arr)
    with pytest.raises(DatasetError, match="checksum mismatch"):
        join_parts(dirs, tmp_path / "j3")
    shutil.rmtree(tmp_path / "j3", ignore_errors=True)


def test_texture_filter_is_recorded_and_resume_in_the_other_mode_refused(tmp_path):
    root = generate_maze("cpu-few-s", tmp_path / "n", texture_filter="nearest", **TINY)
    ds = ShardedDataset(root)
    assert ds.manifest["config"]["texture_filter"] == "nearest"
    # nearest is recorded in the request by absence, as in sets from before the option
    assert "texture_filter" not in json.loads((root / "dataset.json").read_text())
    (root / "manifest.json").unlink()  # as if killed before the end
    with pytest.raises(DatasetError, match="texture_filter"):
        generate_maze("cpu-few-s", root, **TINY)  # default: mip
    generate_maze("cpu-few-s", root, texture_filter="nearest", **TINY)  # resumes
    assert (root / "manifest.json").exists()
    mip = generate_maze("cpu-few-s", tmp_path / "m", **{**TINY, "scale": 0.001})
    assert json.loads((mip / "dataset.json").read_text())["texture_filter"] == "mip"
    shutil.rmtree(mip / "shard-00000")
    (mip / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="texture_filter"):
        generate_maze("cpu-few-s", mip, texture_filter="nearest", **{**TINY, "scale": 0.001})
    with pytest.raises(DatasetError, match="--texture-filter"):
        generate_maze("cpu-few-s", tmp_path / "x", texture_filter="linear", **TINY)
