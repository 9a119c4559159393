"""The one dataset writer (data/writer.py) and the env key and table every manifest names
(data/spec.py env_table_of): the field order, the env fields of each family, the rule that
infers them for manifests written before they existed, and the refusals."""

import json

import pytest

from helpers import tiny_dataset
from l2world.data.format import DatasetError, read_json
from l2world.data.spec import (CARTPOLE_ENV_TABLE, TASK_ENV_TABLE, EnvTable, env_table_of)
from l2world.data.writer import write_manifest
from l2world.runs import env_ids

ORDER = ["format", "schema_version", "kind", "name", "split", "l2world_version", "config",
         "envs_file", "env_overlap_with_training_sets", "spec", "manifest_version", "env_key",
         "env_table", "shards", "generation_seconds", "workers"]


@pytest.fixture(scope="module")
def cartpole(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("w"))


def test_manifest_fields_in_the_documented_order(cartpole):
    manifest = read_json(cartpole / "manifest.json")
    assert list(manifest) == ORDER
    assert env_table_of(manifest, cartpole) == CARTPOLE_ENV_TABLE
    assert env_ids(cartpole, manifest) == [e["id"] for e in read_json(cartpole / "envs.json")[
        "envs"]]


def _legacy(manifest: dict) -> dict:
    return {k: v for k, v in manifest.items()
            if k not in ("manifest_version", "env_key", "env_table")}


def test_older_manifests_get_todays_rule(cartpole, tmp_path):
    manifest = read_json(cartpole / "manifest.json")
    assert env_table_of(_legacy(manifest), cartpole) == CARTPOLE_ENV_TABLE
    maze = tmp_path / "maze"
    maze.mkdir()
    (maze / "tasks.json").write_text(json.dumps({"tasks": [{"task_id": "a"}]}))
    files = {"frames": {}, "task_id": {}, "env_index": {}}
    old = {"shards": [{"name": "shard-00000", "files": files}]}
    assert env_table_of(old, maze) == TASK_ENV_TABLE
    assert env_table_of({"shards": [{"files": {"obs": {}}}]}, tmp_path) == EnvTable(None, None)


@pytest.mark.parametrize("field", ["env_key", "env_table"])
def test_a_new_manifest_without_its_env_fields_is_refused(cartpole, tmp_path, field):
    manifest = read_json(cartpole / "manifest.json")
    del manifest[field]
    with pytest.raises(DatasetError, match=f"{tmp_path / 'manifest.json'}: no '{field}'"):
        write_manifest(tmp_path, manifest)
    assert not (tmp_path / "manifest.json").exists()


def test_bad_env_fields_are_refused(cartpole):
    manifest = read_json(cartpole / "manifest.json")
    with pytest.raises(DatasetError, match="env_key 'world_id' is not a key of its shards"):
        env_table_of({**manifest, "env_key": "world_id"}, cartpole)
    with pytest.raises(DatasetError, match="env_table must be null or"):
        env_table_of({**manifest, "env_table": {"file": "envs.json"}}, cartpole)
    with pytest.raises(DatasetError, match="envs.json: no list 'worlds'"):
        EnvTable("env_id", "envs.json", "worlds", "id").ids(cartpole)


def test_no_env_key_means_every_trajectory_is_an_env_of_its_own(cartpole):
    manifest = {**read_json(cartpole / "manifest.json"), "env_key": None, "env_table": None}
    assert env_table_of(manifest, cartpole) == EnvTable(None, None)
    assert env_ids(cartpole, manifest) == []
