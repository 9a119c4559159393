"""Two CPU ranks under torchrun (gloo): parameters stay identical on both ranks, each rank reads
only its rows, the loss and weights match one process with the same global batch, and a stop
seen by one rank stops both at the same step."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest
import torch

from helpers import tiny_config, tiny_dataset
from l2world.data.format import ShardedDataset
from l2world.train.data import batch_indices
from l2world.runs import load_run
from l2world.train.trainer import train

TESTS = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CFG = dict(max_steps=8, batch_size=4, log_every=1, ckpt_every=4, threads=1, lr=3e-3)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _torchrun(tmp_path, body: str) -> subprocess.CompletedProcess:
    """Run ``body`` (a script that may use RANK, json, os, signal, sys, torch and dist) on two
    CPU ranks under torchrun."""
    script = tmp_path / "ddp.py"
    script.write_text(f"import json, os, signal, sys\nimport torch, torch.distributed as dist\n"
                      f"sys.path.insert(0, {TESTS!r})\nRANK = int(os.environ['RANK'])\n"
                      + textwrap.dedent(body))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node=2",
                           f"--master-port={_free_port()}", str(script)], env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.slow
@pytest.mark.parametrize("model", ["l2world-raw", "dreamer", "nwm"])
def test_two_ranks_match_one_process(tmp_path, model):
    """Parameters identical on both ranks after every step, for every model family; each rank
    read only its own rows of every global batch (rank r: rows [r B/2, (r+1) B/2) of
    ``batch_indices``); for the deterministic l2world-raw also the same losses and weights as
    one process. (The baselines draw noise per sample, latents or diffusion steps, so a rank's
    half batch draws other noise than the same samples in one process: equal only in
    distribution.)"""
    data = tiny_dataset(tmp_path)
    single = train(tiny_config(model, **CFG), data, tmp_path / "single", progress=False)
    proc = _torchrun(tmp_path, f"""
        from helpers import tiny_config
        import l2world.train.data as td
        import l2world.train.trainer as tr
        from l2world.train.trainer import train
        read = []  # the global row indices this rank's loader read, per step
        orig_gather = td.gather
        def counting_gather(ds, idx, *args):
            read.append(idx.tolist())
            return orig_gather(ds, idx, *args)
        td.gather = counting_gather
        checks = []
        def hook(step):
            flat = torch.cat([p.detach().flatten() for p in built["m"].parameters()])
            both = [torch.empty_like(flat) for _ in range(2)]
            dist.all_gather(both, flat)
            checks.append(bool(torch.equal(both[0], both[1])))
        built = {{}}
        orig = tr.build_model
        def spy(cfg, spec):
            built["m"] = orig(cfg, spec)
            return built["m"]
        tr.build_model = spy
        train(tiny_config({model!r}, **{CFG!r}), {str(data)!r}, {str(tmp_path / 'ddp')!r},
              progress=False, on_step=hook)
        if dist.is_initialized():
            raise SystemExit("process group left open")
        open({str(tmp_path)!r} + f"/checks{{RANK}}.json", "w").write(
            json.dumps({{"equal": checks, "read": read}}))
    """)
    assert proc.returncode == 0, proc.stderr[-3000:]
    n, B, seed = len(ShardedDataset(data)), CFG["batch_size"], tiny_config(model).optim.seed
    for rank in (0, 1):
        checks = json.loads((tmp_path / f"checks{rank}.json").read_text())
        assert checks["equal"] == [True] * CFG["max_steps"]
        mine = [batch_indices(n, B, seed, s)[rank * B // 2:(rank + 1) * B // 2].tolist()
                for s in range(CFG["max_steps"])]
        assert checks["read"] == mine
    if model != "l2world-raw":
        return
    rows = lambda run: [json.loads(line)["loss"]  # noqa: E731
                        for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows(tmp_path / "ddp") == pytest.approx(rows(single), rel=1e-4)
    a, _ = load_run(single)
    b, _ = load_run(tmp_path / "ddp")
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-5, msg=k)


@pytest.mark.slow
def test_stop_on_one_rank_stops_both(tmp_path):
    """SIGTERM on rank 1 only (after its step 3): both ranks stop after step 3 (the flag is
    all-reduced before each step), rank 0 saves that step, and both exit; before, rank 0 went
    on to step 4 and waited in its all-reduce for ever."""
    data = tiny_dataset(tmp_path)
    proc = _torchrun(tmp_path, f"""
        from helpers import tiny_config
        from l2world.train.trainer import train
        def hook(step):
            if RANK == 1 and step == 3:
                os.kill(os.getpid(), signal.SIGTERM)
        try:
            train(tiny_config("l2world-raw", **{CFG!r}), {str(data)!r},
                  {str(tmp_path / 'ddp')!r}, progress=False, on_step=hook)
            result = "finished"
        except KeyboardInterrupt as e:
            result = str(e)
        open({str(tmp_path)!r} + f"/stop{{RANK}}.txt", "w").write(result)
    """)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for rank in (0, 1):
        assert (tmp_path / f"stop{rank}.txt").read_text().startswith("stopped at step 3;")
    assert torch.load(tmp_path / "ddp" / "ckpt.pt", weights_only=False)["step"] == 3
