"""One dataset writer for every family: request, env table, shards and manifest, in that order
(the on-disk format: ``data.format``; what a manifest holds: docs/datasets.md).

A family gives its request, its env table (``data.spec.EnvTable``) and a picklable shard
maker; ``DatasetWriter`` refuses a directory that holds another dataset, resumes a killed run,
writes the shards (``data.pool``) and last the manifest, or for one part of a set its part file
(``data.parts``). Every manifest has the same fields in the same order::

    format, schema_version, kind, name, split, l2world_version, config,
    <the family's facts>, spec, manifest_version, env_key, env_table, shards,
    <timing: generation_seconds, workers>, <the family's tail>

Datasets derived from another (a subset, a join of parts) pass their manifest through
``write_manifest``, which refuses one that does not name its environments.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from l2world import __version__
from l2world.data.format import FORMAT, SCHEMA_VERSION, begin_dataset, write_json_atomic
from l2world.data.parts import part_file, write_part
from l2world.data.pool import write_shards
from l2world.data.spec import MANIFEST_VERSION, DataSpec, EnvTable, env_table_of


def write_manifest(root: Path, manifest: dict) -> Path:
    """Write ``root/manifest.json`` (atomically, last: its presence marks the set complete),
    after checking that a manifest of MANIFEST_VERSION names its env key and table."""
    root = Path(root)
    env_table_of(manifest, root)
    write_json_atomic(root / "manifest.json", manifest)
    return root


@dataclass
class DatasetWriter:
    """Writes one dataset (or part ``part`` = (I, N) of one, whose shard indices are ``only``)
    into ``root``: ``begin``, ``write_env_table``, ``write_shards``, ``finish``."""

    root: Path
    request: dict  # dataset.json: what makes two runs the same dataset
    kind: str
    name: str
    split: str | None
    envs: EnvTable
    part: tuple[int, int] | None = None
    only: range | None = None
    shards: list[dict] = field(default_factory=list)  # manifest entries once written
    timing: dict = field(default_factory=dict)  # the run's fields: seconds, workers

    def __post_init__(self):
        self.root = Path(self.root)

    def begin(self) -> bool:
        """Open ``root`` for this dataset (``format.begin_dataset``); True when it, or this
        part of it, is complete there already."""
        return begin_dataset(self.root, self.request, self.only) or (
            self.part is not None and (self.root / part_file(self.part)).exists())

    def write_env_table(self, table: dict) -> None:
        write_json_atomic(self.root / self.envs.file, table)

    def write_shards(self, make_shard, args: tuple, n_traj: int, shard_traj: int,
                     traj_len: int, workers: int, progress: bool, desc: str,
                     unit: str = "step") -> list[dict]:
        """Every missing shard of this set or part (``pool.write_shards``); their entries."""
        self.shards, seconds = write_shards(self.root, make_shard, args, n_traj, shard_traj,
                                            traj_len, workers, progress, desc, unit, self.only)
        self.timing = {"generation_seconds": round(seconds, 3), "workers": workers}
        return self.shards

    def manifest(self, config: dict, spec: DataSpec, facts: dict | None = None,
                 tail: dict | None = None) -> dict:
        """The manifest of the shards written (field order: the module docstring)."""
        return {"format": FORMAT, "schema_version": SCHEMA_VERSION, "kind": self.kind,
                "name": self.name, "split": self.split, "l2world_version": __version__,
                "config": config, **(facts or {}), "spec": spec.to_dict(),
                "manifest_version": MANIFEST_VERSION, **self.envs.to_manifest(),
                "shards": self.shards, **self.timing, **(tail or {})}

    def finish(self, config: dict, spec: DataSpec, facts: dict | None = None,
               tail: dict | None = None) -> Path:
        """Write the manifest (or this part's part file) last; returns ``root``."""
        manifest = self.manifest(config, spec, facts, tail)
        if self.part is not None:
            write_part(self.root, self.part, self.request, self.only, manifest)
            return self.root
        return write_manifest(self.root, manifest)
