"""The outputs the experiments' stages declare (``runner.Output``): each artefact's path and
the check that it is complete, read from what its writer leaves last (a dataset's manifest, a
checkpoint at the run's last step, a results file's ``.json``)."""

from __future__ import annotations

import json
from pathlib import Path

from l2world.data.format import read_json
from l2world.experiments.runner import Output


def dataset(path: Path) -> Output:
    """A dataset or latent store: complete once its manifest is written (its writer's last
    step, ``data.format``)."""
    path = Path(path)
    return Output(path, (path / "manifest.json").is_file)


def file(path: Path) -> Output:
    """A file written whole (atomically) by its stage: complete when it is there."""
    path = Path(path)
    return Output(path, path.is_file)


def checkpoint(path: Path) -> dict | None:
    """A checkpoint's dict, its tensors memory-mapped (None: not there or not readable)."""
    import torch
    try:
        return torch.load(path, map_location="cpu", mmap=True, weights_only=False)
    except Exception:  # noqa: BLE001 -- missing or torn: the stage writes it again
        return None


def trained(run: Path, optim, data: Path) -> Output:
    """A world-model run (``train.trainer``): ``ckpt.pt`` at its total steps (``optim``: the
    run's OptimConfig; ``data``: its training set, for the epochs-based total)."""
    from l2world.train.trainer import total_steps
    run = Path(run)

    def complete() -> bool:
        ckpt = checkpoint(run / "ckpt.pt")
        shards = read_json(Path(data) / "manifest.json")["shards"]
        n = sum(int(s["n_trajectories"]) for s in shards)
        return ckpt is not None and ckpt.get("step", 0) >= total_steps(optim, n)
    return Output(run, complete)


def vae_trained(run: Path) -> Output:
    """A train-vae run: its checkpoint at the total steps it records."""
    run = Path(run)

    def complete() -> bool:
        ckpt = checkpoint(run / "ckpt.pt")
        return ckpt is not None and ckpt.get("step", 0) >= ckpt.get("total_steps", float("inf"))
    return Output(run, complete)


def result(out: Path, path_of, run: Path, data: Path) -> Output:
    """A result of a run on a dataset in ``out``, named after the run's checkpoint step and the
    dataset's name: complete when ``path_of(dataset name, step)`` exists (``eval.evaluate``'s
    ``.json``, written after its results file; a diagnostic's ``.json``). Checked once the
    run's training has finished, so the step is its last."""
    run, data = Path(run), Path(data)

    def complete() -> bool:
        ckpt = checkpoint(run / "ckpt.pt")
        if ckpt is None:
            return False
        name = read_json(data / "manifest.json")["name"]
        return Path(path_of(name, int(ckpt.get("step", -1)))).is_file()
    return Output(Path(out), complete)


def evaluated(out: Path, run: Path, data: Path, seed: int = 0) -> Output:
    """``l2world evaluate`` of ``run`` on ``data`` into ``out`` (eval seed ``seed``)."""
    from l2world.eval.evaluate import results_path
    return result(out, lambda name, step: results_path(out, Path(run).name, name, step, seed)
                  .with_suffix(".json"), run, data)


def diagnosed(out: Path, what: str, run: Path, data: Path, seed: int = 0) -> Output:
    """Diagnostic ``what`` (``diagnose-<what>__...json``) of ``run`` on ``data`` into ``out``."""
    from l2world.eval.diagnose.common import result_path
    return result(out, lambda name, step: result_path(out, what, Path(run).name, name, step,
                                                      seed), run, data)


def at_step(run: Path, steps: int) -> Output:
    """A run (``train.trainer``) whose ``ckpt.pt`` is at step ``steps`` or later."""
    run = Path(run)

    def complete() -> bool:
        ckpt = checkpoint(run / "ckpt.pt")
        return ckpt is not None and int(ckpt.get("step", 0)) >= steps
    return Output(run, complete)


def older(marker: Path, inputs) -> bool:
    """``marker`` is there and older than one of the existing files of ``inputs``."""
    marker = Path(marker)
    if not marker.is_file():
        return False
    t = marker.stat().st_mtime_ns
    return any(Path(p).is_file() and Path(p).stat().st_mtime_ns > t for p in inputs)


def newer(output: Output, marker: Path, inputs) -> Output:
    """``output``, complete only while ``marker`` (the file its stage writes last) is no older
    than each existing file of ``inputs`` (those its input stages write last), as in make: an
    input stage redone after it (its output deleted, say) makes this stage run again too."""
    marker, inputs = Path(marker), [Path(p) for p in inputs]
    return Output(output.path, lambda: output.complete() and marker.is_file()
                  and not older(marker, inputs))


def report(page: Path, folders) -> Output:
    """A report built from the files under ``folders`` (results, diagnostics): complete once
    its ``page`` (the file the report writes last) is there and no file under them is newer,
    so a redone evaluation makes the report again; checked when the stage's inputs finish."""
    page, folders = Path(page), [Path(d) for d in folders]

    def complete() -> bool:
        files = (p for d in folders if d.is_dir() for p in d.rglob("*"))
        return page.is_file() and not older(page, files)
    return Output(page, complete)


def stamp_path(path: Path) -> Path:
    """Where ``write_stamp`` records the inputs of the stage that wrote ``path``."""
    path = Path(path)
    return path.with_name(path.name + ".stage.json")


def write_stamp(path: Path, stamp: dict) -> None:
    """Record ``stamp`` (a stage's inputs, JSON) beside ``path``, once ``path`` is written."""
    from l2world.data.format import write_json_atomic
    write_json_atomic(stamp_path(path), stamp)


def stamped(path: Path, stamp: dict) -> Output:
    """A file whose stage recorded its inputs with ``write_stamp``: complete when both are
    there and the recorded inputs are ``stamp`` (another config, other runs: written again)."""
    path = Path(path)
    want = json.loads(json.dumps(stamp))

    def complete() -> bool:
        try:
            return path.is_file() and json.loads(stamp_path(path).read_text()) == want
        except (OSError, ValueError):  # no stamp, or a torn one: written again
            return False
    return Output(path, complete)
