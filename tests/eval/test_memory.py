"""Memory-bounded evaluation (``eval.memory``): the plan fits its budget, results do not depend on
the batch, chunk and encoder batch sizes it picks, and evaluating a first-person set of 10K-step
trajectories stays within fixed cost + budget in peak resident memory, the same for 2K steps."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from helpers import tiny_config, tiny_dataset
from l2world.eval import memory
from l2world.eval.evaluate import EvalError, _prepare, evaluate
from l2world.eval.memory import (ENCODE_BATCH, FLUSH_ROW_BYTES, MIN_CHUNK, RESIDENT, Footprint,
                                 TensorPeak, parse_bytes, plan)
from l2world.eval.results import read_results
from l2world.train.trainer import train


def _fp(**kw) -> Footprint:
    return Footprint(**{"L": 2000, "step_bytes": 3073, "state_bytes": 4096, "derived_bytes": 64,
                        "encode_bytes": 100_000, "work_bytes": 50_000, "n_metrics": 6, **kw})


def test_the_plan_fits_its_budget_shrinking_the_chunk_before_the_batch():
    fp = _fp()
    whole = plan(fp, 16, 512, 1 << 40)
    assert (whole.batch_size, whole.chunk, whole.encode_batch) == (16, 1999, ENCODE_BATCH)
    assert 16 * fp.per_trajectory(1999) > 100 << 20  # 16 whole trajectories: ~120 MiB
    mid = plan(fp, 16, 512, 64 << 20)
    assert mid.batch_size == 16 and MIN_CHUNK <= mid.chunk < 1999
    # live bytes are fitted to 1 / RESIDENT of the budget (the heap keeps freed blocks) ...
    live = (64 << 20) // RESIDENT
    assert mid.estimated_bytes <= live
    # ... of which the encoder's batch takes at most a quarter, the writer's buffer an eighth
    assert mid.encode_batch * fp.encode_bytes <= live // 4 < (mid.encode_batch + 1) * 100_000
    assert mid.flush_rows * FLUSH_ROW_BYTES <= live // 8
    small = plan(fp, 16, 512, 4 << 20)
    assert small.batch_size < 16 and small.estimated_bytes <= (4 << 20) // RESIDENT
    one = plan(fp, 16, 512, 3 << 19)
    assert one.batch_size == 1 and 1 <= one.chunk < MIN_CHUNK and one.encode_batch >= 1
    with pytest.raises(EvalError, match=r"--max-bytes 1000: below the \d+ bytes"):
        plan(fp, 16, 512, 1000)
    # a cache that grows per step (attention) and restarts cost more: fewer trajectories
    assert plan(_fp(state_growth=1024), 16, 512, 64 << 20).batch_size < 16
    r = plan(_fp(lookback=50, restarts=3), 16, 512, 64 << 20)
    assert r.estimated_bytes <= live and r.chunk < mid.chunk
    raw = plan(_fp(encode_bytes=0, derived_bytes=0), 16, 512, 64 << 20)  # nothing to encode
    assert raw.encode_batch == 0


def test_sizes_and_the_default_budget(monkeypatch):
    assert parse_bytes("2G") == 2 << 30 and parse_bytes("512M") == 512 << 20
    assert parse_bytes("1.5k") == 1536 and parse_bytes("4096") == 4096
    assert parse_bytes("8GiB") == 8 << 30
    for bad in ("x", "-1", "0", "2Q"):
        with pytest.raises(ValueError, match="not a positive size"):
            parse_bytes(bad)
    monkeypatch.setattr(memory, "available_bytes", lambda: 1000)
    assert memory.default_max_bytes() == 500
    monkeypatch.setattr(memory, "available_bytes", lambda: None)
    assert memory.default_max_bytes() == 2 << 30
    assert memory.available_bytes is not None  # the real one reads os.sysconf here


def test_tensor_peak_counts_what_ops_make_while_it_is_live():
    outside = torch.zeros(1000)
    with TensorPeak() as m:
        a = torch.ones(1000)  # 4000 B
        b = a * 2  # 4000 B more: the peak
        del a, b
        c = outside[:500].view(10, 50)  # a view of a tensor from outside: nothing
        c.add_(1)  # in place: nothing
        d = torch.ones(250)
    assert m.peak == 8000 and m.live == 1000
    del c, d


class _Doubler:
    """A model whose prepare_inputs adds obs x 2 per step, recording the steps of each call."""

    def __init__(self):
        self.calls = []

    def prepare_inputs(self, x):
        self.calls.append(x["obs"].shape[0] * x["obs"].shape[1])
        return {**x, "twice": x["obs"] * 2}


def test_prepare_inputs_in_pieces_of_the_encoder_batch():
    x = {"obs": torch.arange(5 * 7 * 3.0).view(5, 7, 3), "action": torch.arange(35).view(5, 7),
         "env_id": torch.arange(5)}
    for frames in (0, 1, 3, 7, 10, 35, 100):
        m = _Doubler()
        out = _prepare(m, x, frames)
        assert torch.equal(out["twice"], x["obs"] * 2) and out["obs"] is x["obs"]
        assert max(m.calls) <= (frames or 35) and sum(m.calls) == 35, (frames, m.calls)


def _sorted_rows(path) -> dict:
    res = read_results([path])
    order = np.lexsort([res[c] for c in ("metric", "k", "t", "trajectory")])
    return {k: np.asarray(v)[order] for k, v in res.items()}


def _same_rows(a, b, rtol=1e-5, atol=1e-7) -> None:
    want, got = _sorted_rows(a), _sorted_rows(b)
    assert len(got["value"]) == len(want["value"]) > 0
    for k in set(want) - {"env_code"}:  # codes follow the order env ids were first met
        if k == "value":
            np.testing.assert_allclose(got[k], want[k], rtol=rtol, atol=atol)
        else:
            assert np.array_equal(got[k], want[k]), k


@pytest.mark.slow
def test_chunked_batches_give_the_same_results(tmp_path):
    """Budgets that force time chunks (with forks and restarts across chunk ends) and smaller
    batches give the rows of one batch of whole trajectories, to float rounding."""
    data = tiny_dataset(tmp_path)
    evalset = tiny_dataset(tmp_path, "eval-seen-4envs", scale=1 / 64)  # 16 x 200 steps
    run = train(tiny_config(max_steps=3), data, tmp_path / "run", progress=False)
    kw = dict(progress=False, threads=1, contexts=(1, 10, 100, 150), horizons=(1, 2, 4, 8),
              restarts=(1, 5, 30), restart_t_min=20, restart_stride=7)
    files, plans = [], []
    for i, budget in enumerate((1 << 40, 9 << 20, 3 << 20, 600 << 10)):
        files.append(evaluate(run, evalset, tmp_path / f"res{i}", max_bytes=budget, **kw))
        plans.append(json.loads(files[-1].with_suffix(".json").read_text())["memory"])
    sizes = [(p["batch_size"], p["chunk"]) for p in plans]
    assert sizes[0] == (16, 199), plans
    assert sizes[1][0] == 16 and sizes[1][1] < 199, plans  # time chunks
    assert 1 < sizes[2][0] < 16, plans  # fewer trajectories per batch
    assert sizes[3][0] == 1 and sizes[3][1] < MIN_CHUNK, plans  # one at a time, short chunks
    for f in files[1:]:
        _same_rows(files[0], f)


PEAK = """
import json, sys, threading, time
from l2world.eval.evaluate import evaluate


def status() -> dict:  # kB fields of /proc/self/status
    return {l.split(":")[0]: int(l.split()[1]) * 1024 for l in open("/proc/self/status")
            if l.startswith(("Rss", "Vm"))}


peak, done = [0], []
def watch():
    while not done:
        peak[0] = max(peak[0], status()["RssAnon"])
        time.sleep(0.001)

run, data, warm, out, budget = sys.argv[1:6]
# warm up on a small set: imports, the model, torch's and pyarrow's pools are the fixed cost
evaluate(run, warm, out + "-warm", max_bytes=int(budget), progress=False, threads=1)
fixed = status()
threading.Thread(target=watch, daemon=True).start()
path = evaluate(run, data, out, max_bytes=int(budget), progress=False, threads=1)
done.append(1)
end = status()
info = json.loads(path.with_suffix(".json").read_text())
print(json.dumps({"fixed": fixed, "end": end, "peak_anon": max(peak[0], end["RssAnon"]),
                  "memory": info["memory"], "seconds": info["seconds"], "path": str(path)}))
"""
# glibc keeps what is freed (no trimming, no mmap for blocks under 32 MiB), so RssAnon holds its
# high-water mark between polls: a short encoder batch cannot slip between two of them
MALLOC = {"MALLOC_TRIM_THRESHOLD_": str(1 << 40), "MALLOC_MMAP_THRESHOLD_": str(32 << 20),
          "MALLOC_ARENA_MAX": "1"}


@pytest.fixture(scope="module")
def first_person(tmp_path_factory):
    """(an l2world-image run, first-person eval sets of 2 trajectories x 2000 and x 10,000
    frames of 32 x 32, the short frame set the run's VAE was trained on)."""
    from l2world.config import build
    from l2world.data.maze import generate_maze
    from l2world.train.encode import encode_dataset
    from l2world.train.vae import train_vae
    from l2world.train.vae_config import PRESETS, VAETrainConfig
    root = tmp_path_factory.mktemp("fp")
    frames = generate_maze("custom-e2-n9-l24-f96", root / "maze", progress=False)
    vcfg = build(VAETrainConfig, PRESETS, ["tiny"], {"resolution": 32, "max_steps": 2})
    vae = train_vae(vcfg, frames, root / "vae", progress=False)
    latents = encode_dataset(vae, frames, root / "latents", progress=False)
    run = train(tiny_config("l2world-image", ("maze-tiny",), max_steps=1), latents,
                root / "run", progress=False)
    sets = {L: generate_maze(f"eval-seen-custom-e2-n9-l{L}", root / f"eval{L}", scale=1 / 8,
                             progress=False) for L in (2000, 10_000)}
    return run, sets, frames


BUDGET = 16 << 20


def _peak(tmp_path, run, data, warm, budget: int) -> dict:
    script = tmp_path / "peak.py"
    script.write_text(textwrap.dedent(PEAK))
    env = {**os.environ, "OMP_NUM_THREADS": "1", **MALLOC}
    proc = subprocess.run([sys.executable, str(script), str(run), str(data), str(warm),
                           str(tmp_path / f"res-{data.name}-{budget}"), str(budget)], env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    mib = lambda v: f"{v / 2**20:.1f} MiB"  # noqa: E731
    fixed, peak = out["fixed"]["RssAnon"], out["peak_anon"]
    print(f"{data.name} --max-bytes {budget}: fixed RssAnon {mib(fixed)}, peak RssAnon "
          f"{mib(peak)} (+{mib(peak - fixed)}), VmHWM {mib(out['end']['VmHWM'])}, RssFile at "
          f"the end {mib(out['end']['RssFile'])}, {out['seconds']} s, plan {out['memory']}")
    return out


@pytest.mark.slow
def test_first_person_evaluation_stays_within_fixed_cost_and_budget(first_person, tmp_path):
    """2 trajectories of 10,000 first-person frames (61 MB as stored) under --max-bytes 16M:
    the peak anonymous RSS of evaluate in a fresh process is at most the fixed cost (RssAnon
    after a warm-up evaluation of a small set in that process) + the budget; the same for
    2,000-step trajectories within 4 MiB; on those, a budget of whole trajectories gives the same rows."""
    run, sets, warm = first_person
    long, short = (_peak(tmp_path, run, sets[L], warm, BUDGET) for L in (10_000, 2000))
    for out in (long, short):
        assert out["memory"]["estimated_bytes"] <= BUDGET
        assert out["peak_anon"] - out["fixed"]["RssAnon"] <= BUDGET
    assert long["memory"]["chunk"] < 9999 and long["memory"]["encode_batch"] < ENCODE_BATCH
    assert long["peak_anon"] <= short["peak_anon"] + (4 << 20)  # flat in the length
    # the same rows as whole trajectories at once (on the 2,000-step set: the 10,000-step one
    # took 210 s more on a loaded core for the same check)
    whole = _peak(tmp_path, run, sets[2000], warm, 1 << 40)
    assert whole["memory"]["chunk"] == 1999 and whole["memory"]["batch_size"] == 2
    assert short["memory"]["chunk"] < 1999
    a, b = _sorted_rows(whole["path"])["value"], _sorted_rows(short["path"])["value"]
    print(f"rows {len(a)}, identical {np.array_equal(a, b, equal_nan=True)}, largest difference "
          f"{np.nanmax(np.abs(a - b)) if len(a) == len(b) else 'n/a'}")
    _same_rows(whole["path"], short["path"])  # encoder batches of 512 vs the plan's: rounding


def test_the_cli_takes_a_size(capsys):
    from l2world.cli import parser
    a = parser().parse_args(["evaluate", "--run", "r", "--dataset", "d", "--out", "o",
                             "--max-bytes", "512M"])
    assert a.max_bytes == 512 << 20
    with pytest.raises(SystemExit) as e:
        parser().parse_args(["evaluate", "--run", "r", "--dataset", "d", "--out", "o",
                             "--max-bytes", "lots"])
    assert e.value.code == 2 and "not a positive size" in capsys.readouterr().err
