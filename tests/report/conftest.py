"""Fixtures of the report tests: two tiny trained image-model runs, evaluated, with strips; the
data comes from the contract test's recipe (tests/models/test_contract.py)."""

import importlib.util
from pathlib import Path

import pytest

from helpers import tiny_config
from l2world.eval.evaluate import evaluate
from l2world.report.strips import StripsConfig, strips
from l2world.train.trainer import train


def _recipes():
    path = Path(__file__).parents[1] / "models" / "test_contract.py"
    spec = importlib.util.spec_from_file_location("contract_recipes", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def image_runs(tmp_path_factory):
    """{"data": the recipe's dict, "runs": [two runs], "results": dir with both evaluations
    (k = 1 and 8) and strips of both runs at T = 1, 10 (k = 1..8)}. Runs A and B differ in
    training length."""
    root = tmp_path_factory.mktemp("image")
    data = _recipes()._image(root)
    runs = [train(tiny_config("l2world-image", ("maze-tiny",), max_steps=steps, threads=1),
                  data["train"], root / name, progress=False)
            for name, steps in (("runA", 4), ("runB", 2))]
    results = root / "results"
    for run in runs:
        evaluate(run, data["eval"], results, batch_size=8, progress=False, restarts=(1,),
                 restart_t_min=2, restart_stride=5, horizons=(1, 8))
    strips(runs, data["eval"], results, StripsConfig(t=(1, 10), k=8, n=2, search=16))
    return {"data": data, "runs": runs, "results": results, "root": root}
