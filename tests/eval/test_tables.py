"""The paper-style tables (report/tables.py) against a by-hand computation on synthetic rows."""

import numpy as np
import pytest
from scipy import stats as sps

from l2world.report.tables import cells, k_step_table, one_step_table, paper_tables


def _res(rows):
    cols = ("model", "train_set", "dataset", "env_id", "seen", "trajectory", "t", "k", "metric",
            "value")
    out = {c: np.array([r[i] for r in rows], dtype=object if i in (0, 1, 2, 3, 8) else None)
           for i, c in enumerate(cols)}
    return out


def _synthetic():
    """Model A on a seen set (envs s0, s1) and an unseen set (u0..u2); env s0 has 3
    trajectories, the others 1; values = env offset + k + T/1000 + trajectory."""
    rng = np.random.default_rng(0)
    rows = []
    for ds, envs, seen in (("eval-seen", ["s0", "s1"], 1), ("eval-unseen", ["u0", "u1", "u2"], 0)):
        j = 0
        for e_i, e in enumerate(envs):
            for _ in range(3 if e == "s0" else 1):
                for t in range(1, 120):  # one-step rows at every t
                    rows.append(("A", "many", ds, e, seen, j, t, 1, "psnr", 20 + e_i + t / 1000
                                 + rng.normal()))
                for T in (1, 10, 100):
                    for k in (2, 4):
                        rows.append(("A", "many", ds, e, seen, j, T, k, "psnr",
                                     20 + e_i - k + T / 1000 + rng.normal()))
                j += 1
    return _res(rows)


def _by_hand(res, seen, T, k):
    m = (res["seen"] == seen) & (res["t"] == T) & (res["k"] == k) & (res["metric"] == "psnr")
    env_means = [res["value"][m & (res["env_id"] == e)].mean()
                 for e in np.unique(res["env_id"][m])]
    n = len(env_means)
    return np.mean(env_means), sps.t.ppf(0.975, n - 1) * np.std(env_means, ddof=1) / np.sqrt(n)


def test_cells_are_means_over_envs_with_t_intervals():
    res = _synthetic()
    c = cells(res, "psnr", [1, 10, 100], [1, 2, 4])
    for seen in (True, False):
        for T in (1, 10, 100):
            for k in (1, 2, 4):
                mean, ci, n = c["A", "many", seen, T, k]
                assert (mean, ci) == pytest.approx(_by_hand(res, int(seen), T, k))
                assert n == (2 if seen else 3)


def test_markdown_layout():
    res = _synthetic()
    md = "\n".join(paper_tables(res, "psnr"))
    head = next(l for l in md.splitlines() if l.startswith("| model | training set | seen T=1"))
    assert head.split(" | ")[2:] == ["seen T=1", "seen T=10", "seen T=100", "unseen T=1",
                                     "unseen T=10", "unseen T=100 |"]
    assert "| model | training set | T | k=1 | k=2 | k=4 |" in md
    assert md.count("| A | many | 10 |") == 2  # one k-step row per split
    c = cells(res, "psnr", [1, 10, 100], [1, 2, 4])
    row = one_step_table(c, [1, 10, 100]).splitlines()[2].split(" | ")
    assert float(row[3].split(" ± ")[0]) == pytest.approx(c["A", "many", True, 10, 1][0],
                                                          rel=1e-3)
    assert k_step_table(c, [1000], [1, 2], True).count("\n") == 1  # no rows at T = 1000
