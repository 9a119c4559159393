"""Results are keyed by the run's name: a second run directory of the same name evaluated into
the same results directory is refused in one line instead of overwriting the first's files."""

import shutil

import pytest

from helpers import tiny_config, tiny_dataset
from l2world.cli import main
from l2world.eval.evaluate import evaluate
from l2world.eval.results import ResultsError
from l2world.train.trainer import train


@pytest.mark.slow
def test_two_runs_named_run_in_one_results_dir(tmp_path, capsys):
    data = tiny_dataset(tmp_path)
    ev = tiny_dataset(tmp_path, "eval-seen-4envs", scale=1 / 256)
    first = train(tiny_config(max_steps=1), data, tmp_path / "a" / "run", progress=False)
    second = tmp_path / "b" / "run"
    shutil.copytree(first, second)  # the same name in another directory
    res = tmp_path / "results"
    path = evaluate(first, ev, res, progress=False)
    before = path.read_bytes()
    with pytest.raises(ResultsError, match="another run named 'run'"):
        evaluate(second, ev, res, progress=False)
    assert main(["evaluate", "--run", str(second), "--dataset", str(ev), "--out", str(res),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(tmp_path / "a" / "run") in err, err
    assert path.read_bytes() == before and len(list(res.glob("*.parquet"))) == 1
    assert evaluate(first, ev, res, progress=False) == path  # the same run: rewritten
    shutil.rmtree(first)  # the first run is gone (moved, removed): its name is free
    assert evaluate(second, ev, res, progress=False) == path
