"""docs/benchmarks.md "GSA chunk form": torch.profiler of one fwd + bwd of ``gsa_chunk`` at
D=128, H=4, M=64, B=16, T=1000, C=16, one thread, for a path ("factorised" or "exact").

    taskset -c 1 env OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE python benchmark/gsa_profile.py factorised
"""

import sys

import torch
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

from l2world.models.ops.gsa.chunk import gsa_chunk_path

path = sys.argv[1] if len(sys.argv) > 1 else "factorised"
torch.set_num_threads(1)
B, T, H, K, M = 16, 1000, 4, 32, 64
gen = torch.Generator().manual_seed(0)
q, k, v = (torch.randn(B, T, H, K, generator=gen).requires_grad_() for _ in range(3))
f = torch.randn(B, T, H, M, generator=gen).requires_grad_()


def run():
    g = F.logsigmoid(f) / 8
    o, _ = gsa_chunk_path(q, k, v, -torch.expm1(g), g, chunk_size=16, path=path)
    o.square().mean().backward()


run()
run()
with profile(activities=[ProfilerActivity.CPU]) as prof:
    run()
print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12,
                                max_name_column_width=32))
