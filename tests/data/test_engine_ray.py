"""`generate maze --engine ray`: one Ray task per part on a real local cluster (2 CPUs), joined
into the bytes of a local run; resume, the choice of N and the one-line errors."""

import functools
import json
import subprocess
import sys

import pytest

from l2world.cli import main
from l2world.data.engines import choose_parts, generate_in_parts
from l2world.data.format import DatasetError
from l2world.data.maze import generate_maze
from l2world.data.parts import RUN_FIELDS

# the smallest CLI set of 2 shards: 2 trajectories of 4097 steps, one per shard
SET = ["--envs", "2", "--traj-len", "4097", "--frames", "8194"]
# cpu-few-s at this scale: 4 trajectories x 100 steps, one per shard: 4 shards
TINY = {"scale": 0.004, "progress": False, "shard_frames": 100}


def _assert_same_set(a, b) -> dict:
    """Every file of a and b byte-equal but manifest.json, equal but its run fields; returns
    b's run fields."""
    files = {r: sorted(p.relative_to(r).as_posix() for p in r.rglob("*") if p.is_file())
             for r in (a, b)}
    assert files[a] == files[b]
    assert [f for f in files[a] if (a / f).read_bytes() != (b / f).read_bytes()] == [
        "manifest.json"]
    ma, mb = (json.loads((r / "manifest.json").read_text()) for r in (a, b))
    assert {k: v for k, v in ma.items() if k not in RUN_FIELDS} == {
        k: v for k, v in mb.items() if k not in RUN_FIELDS}
    return {k: mb[k] for k in RUN_FIELDS}


@pytest.fixture(scope="module")
def cluster():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()  # stops the cluster's processes, which this process started


@pytest.mark.slow
def test_cli_on_a_cluster_at_an_address_joins_to_the_local_run(cluster, tmp_path):
    local, joined = tmp_path / "local", tmp_path / "ray"
    assert main(["generate", "maze", *SET, "--out", str(local), "--no-progress"]) == 0
    run = subprocess.run([sys.executable, "-m", "l2world.cli", "generate", "maze", *SET,
                          "--out", str(joined), "--engine", "ray", "--address", cluster],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "2/2" in run.stderr  # parts done out of N (default: min(2 shards, 2 CPUs // 1))
    assert _assert_same_set(local, joined)["workers"] == 2  # one worker in each of 2 parts


@pytest.mark.slow
def test_rerun_skips_finished_parts_and_keeps_their_n(cluster, tmp_path, capsys):
    local = generate_maze("cpu-few-s", tmp_path / "local", **TINY)
    root = tmp_path / "ray"
    generate_maze("cpu-few-s", root, part=(1, 3), **TINY)  # what a killed run left behind
    stamp = (root / "shard-00000" / "frames.npy").stat().st_mtime_ns
    # 2 workers per part: part 3 (2 shards) runs its pool of 2 processes inside its Ray task
    generate = functools.partial(generate_maze, "cpu-few-s", root, workers=2, **TINY)
    with pytest.raises(DatasetError, match="holds parts of N = 3; rerun with --parts 3"):
        generate_in_parts(generate, root, 4, parts=2, workers=2)
    generate_in_parts(generate, root, 4, workers=2)  # N from the part there, not the CPUs
    assert "1/3" in capsys.readouterr().err  # the bar starts with part 1 done
    assert (root / "shard-00000" / "frames.npy").stat().st_mtime_ns == stamp
    assert _assert_same_set(local, root)["workers"] == 1 + 2 + 2
    manifest = (root / "manifest.json").stat().st_mtime_ns
    assert generate_in_parts(generate, root, 4, parts=5) == root  # complete: returns at once
    assert (root / "manifest.json").stat().st_mtime_ns == manifest


@pytest.mark.slow
def test_a_failing_part_is_one_line(cluster, tmp_path, capsys):
    other = tmp_path / "other"  # holds only the request of another set: every part refuses it
    other.mkdir()
    (other / "dataset.json").write_bytes(
        (generate_maze("cpu-few-s", tmp_path / "x", **TINY) / "dataset.json").read_bytes())
    code = main(["generate", "maze", *SET, "--out", str(other), "--engine", "ray",
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "holds a different dataset" in err and "Traceback" not in err
    generate = functools.partial(generate_maze, "cpu-few-s", tmp_path / "y", **TINY)
    with pytest.raises(DatasetError, match=r"--workers 3: no node .* \(most: 2\)"):
        generate_in_parts(generate, tmp_path / "y", 4, workers=3)  # else it waits forever


def test_choose_parts(tmp_path):
    assert choose_parts(tmp_path, 10, None, cpus=16, workers=4) == 4
    assert choose_parts(tmp_path, 3, None, cpus=16, workers=1) == 3  # never more than shards
    assert choose_parts(tmp_path, 3, None, cpus=1, workers=8) == 1
    assert choose_parts(tmp_path, 10, 7, cpus=2, workers=1) == 7
    with pytest.raises(DatasetError, match="use 1 <= N <= 10"):
        choose_parts(tmp_path, 10, 0, cpus=2, workers=1)
    with pytest.raises(DatasetError, match="has 3 shards"):
        choose_parts(tmp_path, 3, 5, cpus=2, workers=1)
    (tmp_path / "part-0002-of-0005.json").write_text("{}")
    assert choose_parts(tmp_path, 10, None, cpus=2, workers=1) == 5
    (tmp_path / "part-0001-of-0004.json").write_text("{}")
    with pytest.raises(DatasetError, match="several N"):
        choose_parts(tmp_path, 10, None, cpus=2, workers=1)


@pytest.mark.parametrize("args, message", [
    (["cartpole", "--dataset", "1-env", "--engine", "ray"], "only first-person maze sets"),
    (["maze", *SET, "--view", "topdown-raw", "--engine", "ray"], "only first-person maze"),
    (["maze", *SET, "--engine", "ray", "--part", "1/2"], "drop --part 1/2"),
    (["maze", *SET, "--parts", "2"], "--parts applies to --engine ray only"),
    (["maze", *SET, "--address", "auto"], "--address applies to --engine ray only"),
])
def test_bad_engine_flags_are_one_line(tmp_path, capsys, args, message):
    assert main(["generate", *args, "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "d").exists()


def test_ray_missing_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    assert main(["generate", "maze", *SET, "--out", str(tmp_path / "d"), "--engine",
                 "ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("l2world generate: error: --engine ray needs Ray: pip install "
                   "'l2world[cluster]'")
