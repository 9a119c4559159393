"""Writing a run directory (its layout: ``l2world.runs``): create it or check that it holds this
same run (``prepare_run``), and initialise a model from another run (``init_from``)."""

from __future__ import annotations

from pathlib import Path

from l2world import __version__
from l2world.config import diff
from l2world.data.format import read_json, write_json_atomic
from l2world.data.spec import spec_of
from l2world.models.base import WorldModel, get_model
from l2world.runs import RunError, env_ids, manifest_digest, read_checkpoint_file, with_defaults
from l2world.run_config import RUNTIME_KEYS, RunConfig


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def prepare_run(out: Path, cfg: RunConfig, ds_dir: Path, manifest: dict) -> dict:
    """Create the run dir, or check that an existing one is this same run (then it resumes)."""
    ids = env_ids(ds_dir, manifest)  # a dataset that does not name its envs is refused first
    meta = {"l2world_version": __version__, "run": cfg.to_dict(),
            "spec": spec_of(manifest).to_dict(),
            "dataset": {"path": str(Path(ds_dir).resolve()), "name": manifest["name"],
                        "kind": manifest["kind"], "manifest_sha256": manifest_digest(ds_dir),
                        # the data seed, next to the run's own optim.seed (init, batches)
                        "seed": manifest.get("config", {}).get("seed")}}
    cpath = out / "config.json"
    if cpath.exists():
        old = read_json(cpath)
        if "run" not in old:
            raise RunError(f"{out}: a run of an older l2world version (no sectioned config); "
                           "train into a new --out")
        before = {**old["run"], "model": with_defaults(get_model(old["run"]["model_name"]).Config,
                                                       old["run"]["model"])}
        changes = {k: v for k, v in diff(_flat(before), _flat(meta["run"])).items()
                   if k not in RUNTIME_KEYS}
        changes.update({f"dataset.{k}": v for k, v in
                        diff(old.get("dataset", {}), meta["dataset"]).items() if k != "path"})
        if changes:
            raise RunError(f"{out} holds a run with a different config ({changes}); "
                           "use another --out, or the same options to resume it")
        if old["run"] != meta["run"]:  # runtime keys changed: record the new ones
            old["run"] = meta["run"]
            write_json_atomic(cpath, old)
        return old
    if out.exists() and any(out.iterdir()):
        raise RunError(f"{out} exists, is not empty and holds no l2world run; use another --out")
    out.mkdir(parents=True, exist_ok=True)
    # cart-pole's parameters too: the best-matching error reads them (eval.evaluate)
    table = read_json(ds_dir / "envs.json") if manifest.get("kind") == "cartpole" else {}
    write_json_atomic(out / "train_envs.json", {"ids": ids, **table})
    write_json_atomic(cpath, meta)
    return meta


def _source_n_actions(ckpt: Path) -> int | None:
    """n_actions of the run a checkpoint belongs to (RUN/ckpt.pt, RUN/snapshots/*.pt)."""
    for cpath in (ckpt.parent / "config.json", ckpt.parent.parent / "config.json"):
        if cpath.is_file():
            return int(read_json(cpath)["spec"]["n_actions"])
    return None


def init_from(model: WorldModel, path: str | Path) -> dict:
    """Copy the weights of another run (dir or checkpoint file) into ``model`` where names and
    shapes match, except the frozen VAE (``vae.*``): the paper's transfer recipe (a new VAE,
    the transition model initialised from the other domain). A source with another number of
    actions (mazes 17, MiniWorld 3) gets a new action encoder: the [n_actions, D] tables whose
    first dimension is the two action counts are left at their fresh init, and said so; any
    other shape mismatch is an error. Returns {"loaded", "skipped", "reinitialised"}."""
    p = Path(path)
    p = p / "ckpt.pt" if p.is_dir() else p
    if not p.is_file():
        raise RunError(f"optim.init_from: {p} is not a run directory or checkpoint file")
    theirs = read_checkpoint_file(p)["model"]
    ours = model.state_dict()
    n_ours, n_theirs = model.spec.n_actions, _source_n_actions(p)
    take, fresh, clash = {}, [], []
    for k, v in theirs.items():
        if k.startswith("vae.") or k not in ours:
            continue
        if ours[k].shape == v.shape:
            take[k] = v
        elif (v.ndim == 2 and ours[k].shape == (n_ours, v.shape[1])
              and n_theirs not in (None, n_ours) and v.shape[0] == n_theirs):
            fresh.append(k)
        else:
            clash.append(f"{k} {tuple(v.shape)} there, {tuple(ours[k].shape)} here")
    if clash:
        raise RunError(f"optim.init_from: {p} has tensors of other shapes ({'; '.join(clash)}); "
                       "only the action encoder may differ (another number of actions)")
    if not take:
        raise RunError(f"optim.init_from: {p} shares no weights with this model")
    model.load_state_dict(take, strict=False)
    if fresh:
        print(f"init_from: new action encoder ({', '.join(fresh)} reinitialised): {p} has "
              f"{n_theirs} actions, this data {n_ours}")
    return {"loaded": sorted(take), "reinitialised": sorted(fresh),
            "skipped": sorted(set(ours) - set(take) - {k for k in ours if k.startswith("vae.")})}


