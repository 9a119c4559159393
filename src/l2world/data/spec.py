"""What a dataset holds, for a model: the observation and action spec in its manifest.

A world model is built from this spec, never from its own defaults: the observation kind
(``raw`` state vectors, ``image`` frames, ``latent`` VAE codes), the key, shape and dtype of
the observation, the number of discrete actions, which keys mark episode boundaries, and the
normalisation of raw observations. Generators write it into ``manifest.json`` under ``"spec"``;
manifests written before the spec existed get it derived from their kind (``spec_of``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from l2world.data.format import DatasetError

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
