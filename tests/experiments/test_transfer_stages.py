"""``l2world transfer`` on the stage runner, its heavy steps replaced by fakes that write the
artefacts the real ones leave last (checkpoints, manifests, evaluation sidecars): a second run
skips every stage, summary included; a deleted output redoes its stage and what depends on it.
The real chain is tests/train/test_transfer.py (slow)."""

import json
from pathlib import Path

import pytest
import torch

from l2world.eval.evaluate import results_path
from l2world.train import transfer
from test_fresh_outputs import age


class FakeSet:
    """ShardedDataset's manifest and length from a fake set's manifest.json."""

    def __init__(self, path):
        self.manifest = json.loads((Path(path) / "manifest.json").read_text())

    def __len__(self):
        return self.manifest["n"]


def manifest(path, name, n=4):
    Path(path).mkdir(parents=True, exist_ok=True)
    (Path(path) / "manifest.json").write_text(json.dumps(
        {"name": name, "n": n, "config": {"traj_len": 8}}))
    return Path(path)


@pytest.fixture
def study(tmp_path, monkeypatch):
    """run() -> the calls the fakes got in one run_transfer of the tiny preset."""
    calls = []

    def train_vae(vcfg, data, out, progress):
        calls.append("vae")
        out.mkdir(parents=True, exist_ok=True)
        torch.save({"step": 3, "total_steps": 3}, out / "ckpt.pt")
        return out

    def encode(vae, data, out, progress, threads):
        calls.append("latents")
        return manifest(out, "mw")

    def subset(src, frac, out):
        calls.append(f"subset {out.name}")
        return manifest(out, "mw", n=round(4 * frac))

    def train(rc, data, run, progress):
        calls.append(f"train {run.name}")
        run.mkdir(parents=True, exist_ok=True)
        torch.save({"step": cfg.steps}, run / "ckpt.pt")

    def evaluate(run, ds, results, **kw):
        calls.append(f"evaluate {run.name}")
        results.mkdir(parents=True, exist_ok=True)
        name = FakeSet(ds).manifest["name"]
        results_path(results, run.name, name, cfg.steps, 0).with_suffix(".json").write_text("{}")

    def report(dirs, out):
        calls.append("report")
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.md").write_text("")

    monkeypatch.setattr("l2world.train.vae.train_vae", train_vae)
    monkeypatch.setattr("l2world.train.encode.encode_dataset", encode)
    monkeypatch.setattr("l2world.train.trainer.train", train)
    monkeypatch.setattr("l2world.eval.evaluate.evaluate", evaluate)
    monkeypatch.setattr("l2world.report.report.report", report)
    monkeypatch.setattr(transfer, "subset", subset)
    monkeypatch.setattr(transfer, "ShardedDataset", FakeSet)
    monkeypatch.setattr(transfer, "_vae_config", lambda *a: None)
    monkeypatch.setattr(transfer, "_run_config", lambda *a: None)
    monkeypatch.setattr(transfer, "summarise", lambda *a: {"runs": [], "paired": []})
    monkeypatch.setattr(transfer, "plot_transfer", lambda s, p: p.write_text(""))
    cfg = transfer.build(transfer.TransferConfig, transfer.PRESETS, ["tiny"])
    maze = tmp_path / "maze"
    maze.mkdir()
    (maze / "config.json").write_text("{}")
    train_set, unseen = manifest(tmp_path / "mw", "mw"), manifest(tmp_path / "ev", "ev-unseen")
    out = tmp_path / "study"

    def run():
        calls.clear()
        transfer.run_transfer(cfg, maze, train_set, [unseen], out, progress=False)
        age(out)  # what the next run writes is newer
        return list(calls)
    return run, out


RUNS = ["pretrained-f050", "scratch-f050", "pretrained-f100", "scratch-f100"]


def test_a_second_run_skips_every_stage(study):
    run, out = study
    assert run() == ["vae", "latents", "subset f050", *(f"train {r}" for r in RUNS[:2]),
                     "subset f100", *(f"train {r}" for r in RUNS[2:]),
                     *(f"evaluate {r}" for r in RUNS), "report"]
    s = json.loads((out / "transfer.json").read_text())
    assert [r["n_trajectories"] for r in s["runs"]] == [2, 2, 4, 4]
    assert run() == []  # evaluations and the summary included


def test_a_deleted_output_redoes_its_stage_and_what_depends_on_it(study):
    run, out = study
    run()
    next(out.glob("results/pretrained-f050__*.json")).unlink()
    assert run() == ["evaluate pretrained-f050", "report"]
    (out / "runs/scratch-f100/ckpt.pt").unlink()
    assert run() == ["train scratch-f100", "evaluate scratch-f100", "report"]
    (out / "transfer.md").unlink()
    assert run() == ["report"]
    (out / "data/f050/manifest.json").unlink()
    assert run() == ["subset f050", "train pretrained-f050", "train scratch-f050",
                     "evaluate pretrained-f050", "evaluate scratch-f050", "report"]
    (out / "vae/ckpt.pt").unlink()  # everything downstream of the VAE
    assert run() == ["vae", "latents", "subset f050", *(f"train {r}" for r in RUNS[:2]),
                     "subset f100", *(f"train {r}" for r in RUNS[2:]),
                     *(f"evaluate {r}" for r in RUNS), "report"]


def test_another_config_redoes_the_summary_only(study, monkeypatch):
    run, out = study
    run()
    json_path = out / "transfer.json"
    s = json.loads(json_path.read_text())
    s["config"]["early_t"] = 99  # as if written by a study of another early_t
    json_path.write_text(json.dumps(s))
    assert run() == ["report"]
