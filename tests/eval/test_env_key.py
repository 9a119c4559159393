"""A new environment family whose trajectories name their environment under another key
(``world_id``): training records its environments and evaluation groups trajectories by that
key, so seen flags and the per-env confidence intervals are right (before the manifest named
its env key, evaluate guessed env_id / task_id, and every trajectory of such a family became
an unseen environment of its own)."""

import numpy as np
import pytest

from l2world.data.format import DatasetError, read_json, write_json_atomic
from l2world.data.spec import DataSpec, EnvTable
from l2world.data.writer import DatasetWriter
from l2world.eval.aggregate import error_vs_context
from l2world.eval.evaluate import evaluate
from l2world.eval.results import read_results
from l2world.run_config import build_run_config
from l2world.train.trainer import train

T = 40  # steps per trajectory
WORLDS = EnvTable("world_id", "worlds.json", rows="worlds", id="world")


def toy_shard(worlds: tuple[int, ...], start: int, stop: int) -> dict[str, np.ndarray]:
    """Trajectories [start, stop): world w drifts its 4-d state by 0.01 (w + 1) per step, an
    action adds +-0.02; trajectory i belongs to world ``worlds[i % len(worlds)]``."""
    world = np.array([worlds[i % len(worlds)] for i in range(start, stop)])
    action = np.random.default_rng(start).integers(0, 2, (len(world), T)).astype(np.uint8)
    step = 0.01 * (world[:, None, None] + 1) + 0.02 * (2.0 * action[..., None] - 1)
    obs = np.cumsum(np.broadcast_to(step, (len(world), T, 4)), axis=1).astype(np.float32)
    return {"obs": obs, "action": action,
            "world_id": np.array([f"w-{w}" for w in world], "<U8")}


def toy_family(root, worlds: list[int], per_world: int, split: str):
    """A new family in full: its request, env table, shards and manifest, by DatasetWriter."""
    n = len(worlds) * per_world
    w = DatasetWriter(root, {"kind": "toy", "name": root.name, "worlds": worlds}, "toy",
                      root.name, split, WORLDS)
    w.begin()
    w.write_env_table({"worlds": [{"world": f"w-{k}", "drift": 0.01 * (k + 1)}
                                  for k in worlds]})
    w.write_shards(toy_shard, (tuple(worlds),), n, 8, T, 1, False, "toy")
    return w.finish({"traj_len": T, "n_trajectories": n, "n_envs": len(worlds)},
                    DataSpec("raw", "obs", (4,), "float32", 2))


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy")
    data = toy_family(root / "toy-train", [0, 1, 2], 4, "train")
    ev = toy_family(root / "toy-eval", [0, 1, 7, 8], 3, "eval")  # 0, 1 seen; 7, 8 unseen
    cfg = build_run_config("l2world-raw", ["tiny"], ["seq_len=0", "segment_len=20",
                                                      "max_steps=2", "threads=1"])
    run = train(cfg, data, root / "run", progress=False)
    path = evaluate(run, ev, root / "res", contexts=(1, 10), horizons=(1, 2), progress=False)
    return read_results([path])


def test_rows_name_the_world_and_flag_seen_worlds(results):
    one = (results["metric"] == "mse") & (results["k"] == 1)
    env, seen, traj = results["env_id"][one], results["seen"][one], results["trajectory"][one]
    worlds = np.array(["w-0", "w-1", "w-7", "w-8"])
    assert np.array_equal(env.astype(str), worlds[traj % 4])
    assert np.array_equal(seen, np.isin(env.astype(str), ["w-0", "w-1"]))


def test_confidence_intervals_are_over_worlds(results):
    curve, = error_vs_context(results, metric="mse")
    assert (curve["n_envs"] == 4).all()  # 4 worlds, not 12 trajectories
    assert curve["seen_fraction"] == 0.5


def test_a_manifest_of_the_new_schema_without_its_env_key_is_refused(tmp_path):
    data = toy_family(tmp_path / "toy", [0, 1], 2, "train")
    manifest = read_json(data / "manifest.json")
    del manifest["env_key"]
    write_json_atomic(data / "manifest.json", manifest)
    cfg = build_run_config("l2world-raw", ["tiny"], ["seq_len=0", "max_steps=1"])
    with pytest.raises(DatasetError, match=f"{data / 'manifest.json'}: no 'env_key'"):
        train(cfg, data, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
