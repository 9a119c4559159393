"""The GSA chunk path a trained run takes, and its training step: fwd + bwd of a checkpoint
on its own data (16 x 1000 steps in segments of 250, as `maze-raw-cpu` trains), with the calls
to each path (factorised / exact, ops/gsa/chunk.py) counted. Issue 19: the maze demo's model
outgrew the factorised path's decay range after ~1000 steps, and its steps slowed 1.7x.

    python benchmark/gsa_path_of_run.py RUN DATASET CHECKPOINT REPEATS
"""
import sys, time, collections, numpy as np, torch
import l2world.models.ops.gsa.chunk as ch
from l2world.runs import load_run
from l2world.train.trainer import accumulate
from l2world.data.format import ShardedDataset
torch.set_num_threads(1)
run, data, ck, reps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
stats = collections.Counter(); orig = ch.pick_path
def spy(x, path="auto"):
    p = orig(x, path); stats[p] += 1; return p
ch.pick_path = spy
model, meta = load_run(run, ck); model.train()
ds = ShardedDataset(data)
full = {k: torch.as_tensor(np.stack([ds.window(i, 0, 1000, [k])[k] for i in range(16)])) for k in model.train_keys}
ts = []
for _ in range(reps):
    t0 = time.perf_counter()
    loss, _ = accumulate(model, full, 250)
    ts.append(time.perf_counter() - t0)
print(ck.split("/")[-1], dict(stats), "fwd+bwd s:", [round(t, 2) for t in ts], "loss", float(loss))
