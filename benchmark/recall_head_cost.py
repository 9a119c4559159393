# The recall head's cost per training step: fwd+bwd of the maze-raw-cpu model (D=128, 2 layers)
# on 16 x 1000 steps in segments of 250, with and without recall_head, alternated in one process
# on one thread (docs/results.md, "Maze demo with the recall head").
import time, torch
from l2world.data.spec import DataSpec
from l2world.models.world_model import RawWorldModel, WorldModelConfig
from l2world.models.sequence import detach_state
torch.set_num_threads(1)
spec = DataSpec(obs_kind="raw", obs_key="obs", obs_shape=(75,), obs_dtype="float32", n_actions=3,
                action_key="action", obs_mean=(0.5,) * 75, obs_scale=(0.3,) * 75)
models = {k: RawWorldModel(WorldModelConfig(d_model=128, n_layers=2, n_heads=4, n_slots=64,
                                            recall_head=k == "recall"), spec) for k in ("plain", "recall")}
batch = {"obs": torch.rand(16, 1001, 75), "action": torch.randint(0, 3, (16, 1001))}
def step(m):
    state, t0 = None, time.perf_counter()
    for s in range(0, 1000, 250):
        seg = {k: v[:, s:s + 251] for k, v in batch.items()}
        loss, _, state = m.loss(seg, state)
        loss.backward()
        state = detach_state(state)
    return time.perf_counter() - t0
times = {k: [] for k in models}
for r in range(4):
    for k, m in models.items():
        times[k].append(step(m))
print({k: [round(x, 2) for x in v] for k, v in times.items()})
print("median ratio recall/plain", sorted(a / b for a, b in zip(times["recall"], times["plain"]))[1:3])
