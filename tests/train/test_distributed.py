"""Two CPU ranks under torchrun (gloo): parameters stay identical on both ranks, and the loss
and weights match one process with the same global batch."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest
import torch

from helpers import tiny_config, tiny_dataset
from l2world.train.run import load_run
from l2world.train.trainer import train

TESTS = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CFG = dict(max_steps=8, batch_size=4, log_every=1, ckpt_every=4, threads=1, lr=3e-3)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("model", ["l2world-raw", "dreamer", "nwm"])
def test_two_ranks_match_one_process(tmp_path, model):
    """Parameters identical on both ranks after every step, for every model family; for the
    deterministic l2world-raw also the same losses and weights as one process. (The baselines
    draw noise per sample, latents or diffusion steps, so a rank's half batch draws other noise
    than the same samples in one process: equal only in distribution.)"""
    data = tiny_dataset(tmp_path)
    single = train(tiny_config(model, **CFG), data, tmp_path / "single", progress=False)
    script = tmp_path / "ddp.py"
    script.write_text(textwrap.dedent(f"""
        import json, sys
        import torch, torch.distributed as dist
        sys.path.insert(0, {TESTS!r})
        from helpers import tiny_config
        from l2world.train.trainer import train
        checks = []
        def hook(step):
            flat = torch.cat([p.detach().flatten() for p in model_params()])
            both = [torch.empty_like(flat) for _ in range(2)]
            dist.all_gather(both, flat)
            checks.append(bool(torch.equal(both[0], both[1])))
        import l2world.train.trainer as tr
        built = {{}}
        orig = tr.build_model
        def spy(cfg, spec):
            built["m"] = orig(cfg, spec)
            return built["m"]
        tr.build_model = spy
        model_params = lambda: built["m"].parameters()
        train(tiny_config({model!r}, **{CFG!r}), {str(data)!r}, {str(tmp_path / 'ddp')!r},
              progress=False, on_step=hook)
        if dist.is_initialized():
            raise SystemExit("process group left open")
        open({str(tmp_path)!r} + f"/checks{{__import__('os').environ['RANK']}}.json", "w").write(
            json.dumps(checks))
    """))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node=2",
                           f"--master-port={_free_port()}", str(script)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for rank in (0, 1):
        checks = json.loads((tmp_path / f"checks{rank}.json").read_text())
        assert checks == [True] * CFG["max_steps"]
    if model != "l2world-raw":
        return
    rows = lambda run: [json.loads(line)["loss"]  # noqa: E731
                        for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows(tmp_path / "ddp") == pytest.approx(rows(single), rel=1e-4)
    a, _ = load_run(single)
    b, _ = load_run(tmp_path / "ddp")
    for (k, x), y in zip(a.state_dict().items(), b.state_dict().values()):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-5, msg=k)
