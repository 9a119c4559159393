"""The HTML report as a user sees it: opened in headless Chromium, every image loads from the
page alone and every section is there; it is built from result files alone, and the train
command it shows rebuilds the run's config. Tests on the trained image runs (conftest.py) are
marked slow."""

import json
import re
import shlex
import shutil
import subprocess
import dataclasses
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from helpers import tiny_config, tiny_dataset
import torch

import l2world.eval.evaluate
from l2world.cli import parser
from l2world.cli_help import given
from l2world.commands.evaluate import FLAGS as EVAL_FLAGS
from l2world.commands.train import train_config as _train_config
from l2world.data.format import read_json
from l2world.eval.evaluate import EvalConfig
from l2world.report.html import evaluate_command, train_command
from l2world.report.report import report
from l2world.train.trainer import train

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
         "--virtual-time-budget=10000")
# appended to a copy of the page: after the load event, the number of images that decoded
IMAGE_CHECK = ("<script>window.addEventListener('load', () => { const im = [...document.images];"
               " const d = document.createElement('div'); d.id = 'image-check'; d.textContent = "
               "im.filter(i => i.complete && i.naturalWidth > 0).length + '/' + im.length;"
               " document.body.appendChild(d); });</script>")


def _browser():
    found = next((shutil.which(b) for b in BROWSERS if shutil.which(b)), None)
    if found is None:
        pytest.skip(f"no Chromium found (tried {', '.join(BROWSERS)}): install the Debian "
                    "package chromium (.ci/run does) to open the report as a user does")
    return found


def _chromium(browser, tmp_path, *args):
    out = subprocess.run([browser, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", *args],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


@pytest.mark.slow
def test_the_page_in_chromium_loads_every_image_and_has_every_section(image_runs, tmp_path):
    browser = _browser()
    page = report([image_runs["results"]], tmp_path / "report").with_suffix(".html")
    text = page.read_text()
    srcs = re.findall(r'<img\b[^>]*\bsrc="([^"]{0,40})', text)
    # self-contained: the one-step and k = 8 figures, the strips' PNG and GIF, all inline
    assert len(srcs) == 4 and all(s.startswith("data:image/") for s in srcs)
    alone = tmp_path / "alone" / "page.html"  # away from the figures it was built from
    alone.parent.mkdir()
    alone.write_text(text.replace("</body>", IMAGE_CHECK + "</body>"))
    dom = _chromium(browser, tmp_path, "--dump-dom", alone.as_uri())
    check = re.search(r'<div id="image-check">(\d+)/(\d+)</div>', dom)
    assert check, "the image check did not run"
    assert check.group(1) == check.group(2) == str(len(srcs))
    for section in ("results", "k-step-predictions", "strips", "runs", "evaluations"):
        assert f'id="{section}"' in dom
    for name in ("runA", "runB", "l2world strips --run", "l2world train --dataset",
                 "l2world evaluate --run", "Reference: copy last frame"):
        assert name in dom
    shot = tmp_path / "report.png"
    _chromium(browser, tmp_path, "--window-size=1280,2400", f"--screenshot={shot}",
              alone.as_uri())
    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape == (2400, 1280, 3)
    assert img.std() > 20 and (img < 100).mean() > 0.01  # text and figures, not a blank page


@pytest.mark.slow
def test_the_report_is_built_from_result_files_alone(image_runs, tmp_path, monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("the report loaded a model or evaluated")
    monkeypatch.setattr(l2world.eval.evaluate, "evaluate", refuse)
    monkeypatch.setattr(torch, "load", refuse)  # no checkpoint, hence no model, is read
    results = tmp_path / "results"
    shutil.copytree(image_runs["results"], results)
    a = report([results], tmp_path / "a").with_suffix(".html").read_text()
    b = report([results], tmp_path / "b").with_suffix(".html").read_text()
    assert a == b
    # an evaluation whose run directory is gone is named, not fatal
    side = sorted(p for p in results.glob("runB__*.json"))[0]
    info = json.loads(side.read_text())
    info["checkpoint"]["path"] = str(tmp_path / "gone" / "ckpt.pt")
    side.write_text(json.dumps(info))
    c = report([results], tmp_path / "c").with_suffix(".html").read_text()
    assert "No run found for" in c and "<h3>runA</h3>" in c and "<h3>runB</h3>" not in c


@pytest.mark.slow
def test_the_commands_rebuild_the_runs_and_evaluations_configs(image_runs):
    for run in image_runs["runs"]:
        meta = read_json(run / "config.json")
        cmd = shlex.split(train_command(meta, run))
        assert cmd[:2] == ["l2world", "train"]
        assert _train_config(parser().parse_args(cmd[1:])).to_dict() == meta["run"]
    for side in image_runs["results"].glob("run*.json"):
        info = read_json(side)
        run = image_runs["root"] / info["model"]
        cmd, api = evaluate_command(info, run, image_runs["results"])
        a = parser().parse_args(shlex.split(cmd)[1:])
        assert (Path(a.run), Path(a.out)) == (run, image_runs["results"])
        fields = {f.name for f in dataclasses.fields(EvalConfig)}  # as the CLI passes them on
        cfg = EvalConfig(**{k: v for k, v in given(a, EVAL_FLAGS).items() if k in fields},
                         **api)
        assert json.loads(json.dumps(asdict(cfg))) == info["config"]
        assert api == {}  # every changed setting has its flag


@pytest.mark.slow
def test_the_train_command_of_a_raw_run_rebuilds_its_config(tmp_path):
    cfg = tiny_config("l2world-raw", ("cartpole", "tiny"), max_steps=1, lr=3e-4, grad_clip=0.5)
    run = train(cfg, tiny_dataset(tmp_path), tmp_path / "raw", progress=False)
    meta = read_json(run / "config.json")
    cmd = shlex.split(train_command(meta, run))
    assert cmd[cmd.index("--preset") + 1] == "tiny"
    assert _train_config(parser().parse_args(cmd[1:])).to_dict() == meta["run"]


def _page_in_chromium(browser, tmp_path, text) -> tuple[str, int, int]:
    """(the DOM of the page opened alone, images decoded, images on the page)."""
    alone = tmp_path / "alone-diag" / "page.html"
    alone.parent.mkdir()
    alone.write_text(text.replace("</body>", IMAGE_CHECK + "</body>"))
    dom = _chromium(browser, tmp_path, "--dump-dom", alone.as_uri())
    check = re.search(r'<div id="image-check">(\d+)/(\d+)</div>', dom)
    assert check, "the image check did not run"
    return dom, int(check.group(1)), int(check.group(2))


@pytest.mark.slow
def test_the_page_in_chromium_shows_the_diagnostics_given(image_runs, tmp_path):
    """Diagnostics of an image model (PSNR, frames through its VAE) in the results directory:
    one section per diagnostic, every figure loads."""
    from l2world.eval.diagnose.checkpoints import CheckpointsConfig, diagnose_checkpoints
    from l2world.eval.diagnose.common import DiagnoseError
    from l2world.eval.diagnose.bme import diagnose_bme
    from l2world.eval.diagnose.horizon import HorizonConfig, diagnose_horizon
    from l2world.eval.diagnose.memory import MemoryConfig, diagnose_memory
    from l2world.eval.diagnose.predictive import PredictiveConfig, diagnose_predictive
    from l2world.eval.diagnose.shuffle import ShuffleConfig, diagnose_shuffle
    browser = _browser()
    results = tmp_path / "results"
    shutil.copytree(image_runs["results"], results)
    run, ev, diag = image_runs["runs"][0], image_runs["data"]["eval"], results / "diag"
    shuffle = read_json(diagnose_shuffle(run, ev, diag, ShuffleConfig(fractions=(0.0, 0.5),
                                                                      contexts=(10, 20))))
    assert shuffle["metric"] == "psnr"
    assert all(r["loss"]["seen"]["mean"] == 0 for r in shuffle["rows"] if r["fraction"] == 0)
    diagnose_horizon(run, ev, diag, HorizonConfig(windows=(1, 4, 16), stride=2))
    pc = read_json(diagnose_predictive(run, ev, diag, PredictiveConfig(contexts=(10,), k_max=8,
                                                                       sequences=16)))
    assert pc["error_metric"] == "pixel_mse" and pc["n_sequences"] == 16
    diagnose_memory(run, ev, diag, MemoryConfig(n_envs=2, per_env=3, include_seen=True))
    diagnose_checkpoints(run, [ev], diag, CheckpointsConfig(contexts=(1, 10)))
    with pytest.raises(DiagnoseError, match="cart-pole"):
        diagnose_bme(run, ev, diag)
    text = report([results], tmp_path / "report").with_suffix(".html").read_text()
    dom, loaded, total = _page_in_chromium(browser, tmp_path, text)
    assert loaded == total == 4 + 5  # the report's 4 and one figure per diagnostic
    for what in ("shuffle", "horizon", "predictive-coding", "memory-map", "checkpoints"):
        assert f'id="diagnostic-{what}"' in dom
        assert f"l2world diagnose {what}" in dom or "Python API" in dom
    assert 'id="diagnostic-bme"' not in dom
