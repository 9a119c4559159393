"""The CLI reports exactly the project's own errors (bad input) as one line with exit code 2;
anything else is a bug and keeps its traceback (exit 1)."""

import gzip
import subprocess
import sys

import pytest

from helpers import tiny_config, tiny_dataset
from l2world.cli import main
from l2world.eval.results import ResultsError, result_files
from l2world.train.trainer import train


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such results file" in err[0]


@pytest.mark.slow
def test_a_bug_is_not_reported_as_bad_input(monkeypatch, tmp_path):
    import l2world.report.report as rep

    def broken(*a, **k):
        raise ValueError("an internal bug, not the user's input")

    monkeypatch.setattr(rep, "report", broken)
    with pytest.raises(ValueError, match="internal bug"):
        main(["report", str(tmp_path), "--out", str(tmp_path / "r")])
    code = subprocess.run(
        [sys.executable, "-c", "import l2world.report.report as r; r.report = lambda *a: 1 / 0; "
         "from l2world.cli import main; import sys; sys.exit(main(['report', '.', '--out', 'x']))"],
        cwd=tmp_path, capture_output=True, text=True)
    assert code.returncode == 1 and "ZeroDivisionError" in code.stderr, code.stderr


@pytest.mark.slow
def test_partial_results_of_a_killed_evaluation_are_not_read(tmp_path, capsys):
    data = tiny_dataset(tmp_path)
    run = train(tiny_config(max_steps=2), data, tmp_path / "run", progress=False)
    from l2world.eval.evaluate import evaluate
    done = evaluate(run, data, tmp_path / "res", progress=False)
    part = tmp_path / "res" / "other__x.csv.gz.tmp123"
    with gzip.open(part, "wt") as f:  # what a kill mid-evaluation leaves
        f.write("model,train_set,dataset,env_id,seen,trajectory,t,metric,value\nother,a,x,1,")
    assert result_files([tmp_path / "res"]) == [done]
    assert "ignoring" in capsys.readouterr().out
    with pytest.raises(ResultsError, match="partial results file"):
        result_files([part])
