"""What a dataset holds, for a model: the observation and action spec in its manifest.

A world model is built from this spec, never from its own defaults: the observation kind
(``raw`` state vectors, ``image`` frames, ``latent`` VAE codes), the key, shape and dtype of
the observation, the number of discrete actions, which keys mark episode boundaries, and the
normalisation of raw observations. Generators write it into ``manifest.json`` under ``"spec"``;
manifests written before the spec existed get it derived from their kind (``spec_of``).

Beside it the manifest names where the environments are (``EnvTable``, ``env_table_of``): the
per-trajectory key naming each trajectory's environment (``env_key``) and the file listing the
environments (``env_table``), so training records its environments and evaluation groups
trajectories by env without knowing the family.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from l2world.data.format import DatasetError, read_json

OBS_KINDS = ("raw", "image", "latent")


@dataclass(frozen=True)
class DataSpec:
    obs_kind: str  # "raw" | "image" | "latent"
    obs_key: str  # dataset key of o_t: "obs", "frames", "latent_mean"
    obs_shape: tuple[int, ...]  # per-step shape: (4,), (H, W, 3), (Z,)
    obs_dtype: str  # numpy dtype name of the stored observation
    n_actions: int  # discrete actions a_t in [0, n_actions)
    action_key: str = "action"
    reset_key: str | None = None  # bool [N, T]: o_t starts a new episode inside the trajectory
    terminated_key: str | None = None  # bool [N, T]: the step from o_t ended the episode
    obs_mean: tuple[float, ...] | None = None  # raw: z = (o - mean) / scale
    obs_scale: tuple[float, ...] | None = None
    extra: dict = field(default_factory=dict)  # kind-specific facts (e.g. a latent's VAE)

    def __post_init__(self):
        if self.obs_kind not in OBS_KINDS:
            raise DatasetError(f"spec.obs_kind {self.obs_kind!r}; valid: {', '.join(OBS_KINDS)}")
        if self.n_actions < 1:
            raise DatasetError(f"spec.n_actions must be >= 1, got {self.n_actions}")

    @property
    def step_keys(self) -> tuple[str, ...]:
        """Per-step keys a model of this data reads: observation, action, episode marks."""
        keys = (self.obs_key, self.action_key, self.reset_key, self.terminated_key)
        return tuple(k for k in keys if k)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["obs_shape"] = list(self.obs_shape)
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str = "spec") -> DataSpec:
        try:
            d = dict(d)
            d["obs_shape"] = tuple(d["obs_shape"])
            for k in ("obs_mean", "obs_scale"):
                if d.get(k) is not None:
                    d[k] = tuple(d[k])
            return cls(**d)
        except (KeyError, TypeError) as e:
            raise DatasetError(f"{where}: not a valid dataset spec ({e})") from None


# Per-dimension scale of cart-pole (x, x_dot, theta, theta_dot): the standard deviation of each
# dimension under the noisy expert on 8k-envs-scope12 (0.27, 0.40, 0.055, 0.45; command in
# docs/metrics.md), rounded and then fixed so that errors never depend on a dataset.
CARTPOLE_OBS_MEAN = (0.0, 0.0, 0.0, 0.0)
CARTPOLE_OBS_SCALE = (0.3, 0.4, 0.05, 0.4)


def cartpole_spec() -> DataSpec:
    return DataSpec("raw", "obs", (4,), "float32", 2, reset_key="reset",
                    terminated_key="terminated", obs_mean=CARTPOLE_OBS_MEAN,
                    obs_scale=CARTPOLE_OBS_SCALE)


def maze_spec(resolution: int, n_actions: int = 17) -> DataSpec:
    return DataSpec("image", "frames", (resolution, resolution, 3), "uint8", n_actions)


def spec_of(manifest: dict, where: str = "manifest.json") -> DataSpec:
    """The spec recorded in ``manifest``; derived from the kind for older manifests."""
    if "spec" in manifest:
        return DataSpec.from_dict(manifest["spec"], f"{where}: spec")
    kind = manifest.get("kind")
    if kind == "cartpole":
        return cartpole_spec()
    if kind == "maze":
        return maze_spec(int(manifest["config"]["resolution"]))
    raise DatasetError(f"{where}: no 'spec' and kind {kind!r} has no default spec")


MANIFEST_VERSION = 2
"""Manifests from this version on name their env key and env table (``EnvTable``); older ones
have no ``manifest_version`` and get both inferred (``env_table_of``)."""


@dataclass(frozen=True)
class EnvTable:
    """Where a dataset's environments are: ``key``, the per-trajectory dataset key holding each
    trajectory's env id (None: every trajectory is an env of its own); ``file``, the JSON file
    of the dataset listing its envs (None: no table), one dict per env in the list ``rows``,
    whose field ``id`` holds the env id that ``key`` holds (the ids training records)."""

    key: str | None  # "env_id" (cart-pole), "task_id" (mazes, MiniWorld), "world_id", ...
    file: str | None  # "envs.json", "tasks.json", ...
    rows: str = "envs"
    id: str = "id"

    def to_manifest(self) -> dict:
        table = None if self.file is None else {"file": self.file, "rows": self.rows,
                                                "id": self.id}
        return {"env_key": self.key, "env_table": table}

    def ids(self, root: str | Path) -> list:
        """The env ids of the table in dataset directory ``root`` ([] without a table)."""
        if self.file is None:
            return []
        path = Path(root) / self.file
        try:
            return [row[self.id] for row in read_json(path)[self.rows]]
        except (KeyError, TypeError):
            raise DatasetError(f"{path}: no list {self.rows!r} of envs with field {self.id!r} "
                               "(the manifest's env_table)") from None


CARTPOLE_ENV_TABLE = EnvTable("env_id", "envs.json", "envs", "id")
TASK_ENV_TABLE = EnvTable("task_id", "tasks.json", "tasks", "task_id")  # mazes, MiniWorld
LEGACY_ENV_KEYS = ("env_id", "task_id")


def env_table_of(manifest: dict, root: str | Path) -> EnvTable:
    """The env key and table recorded in the manifest of dataset ``root``; a one-line error if
    a manifest of MANIFEST_VERSION or later lacks either. Manifests written before they were
    recorded get them by the rule readers used until then: the key is the first of
    LEGACY_ENV_KEYS among the shard files, the table is envs.json (ids in "id"), else
    tasks.json (ids in "task_id"), else none."""
    root = Path(root)
    where = root / "manifest.json"
    if "manifest_version" not in manifest:  # a set written before the env fields were
        files = manifest["shards"][0]["files"] if manifest.get("shards") else {}
        key = next((k for k in LEGACY_ENV_KEYS if k in files), None)
        table = next((t for t in (CARTPOLE_ENV_TABLE, TASK_ENV_TABLE)
                      if (root / t.file).exists()), EnvTable(None, None))
        return EnvTable(key, table.file, table.rows, table.id)
    for name in ("env_key", "env_table"):
        if name not in manifest:
            raise DatasetError(f"{where}: no {name!r} (manifest_version "
                               f"{manifest['manifest_version']} records the environments)")
    key, table = manifest["env_key"], manifest["env_table"]
    if key is not None and manifest.get("shards") and key not in manifest["shards"][0]["files"]:
        raise DatasetError(f"{where}: env_key {key!r} is not a key of its shards")
    if table is None:
        return EnvTable(key, None)
    try:
        return EnvTable(key, table["file"], table["rows"], table["id"])
    except (KeyError, TypeError):
        raise DatasetError(f"{where}: env_table must be null or {{file, rows, id}}, got "
                           f"{table!r}") from None
