"""`l2world demo maze --plan tiny` end to end with its models trained on CUDA (the three runs
side by side in their own processes on the one GPU; evaluation runs where the demo puts it)."""

import json

import pytest
import torch

from l2world.cli import main

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA device (torch.cuda.is_available() False)")]


def test_demo_maze_tiny_on_cuda(tmp_path):
    out = tmp_path / "dm"
    assert main(["demo", "maze", "--plan", "tiny", "--out", str(out), "--no-progress",
                 "--set", "device=cuda"]) in (0, None)
    for run in ("many", "few", "short"):
        cfg = json.loads((out / "runs" / run / "config.json").read_text())["run"]
        assert cfg["runtime"]["device"] == "cuda"
        ckpt = torch.load(out / "runs" / run / "ckpt.pt", weights_only=False)
        assert ckpt["step"] == 4 and ckpt["cuda_rng"] is not None  # trained there
    assert list((out / "results").glob("many__eval-unseen*.parquet"))
    md = (out / "report" / "report.md").read_text()
    assert "## The paper's maze findings at this budget" in md
    assert (out / "report" / "report.html").exists()
