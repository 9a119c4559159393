"""The metric registry (``eval.metrics``): one declaration per metric, read by the report, the
findings and the diagnostics alike; SSIM is higher-is-better everywhere; a metric declared in
one place is picked, labelled, drawn with its reference and tabulated by the report."""

import matplotlib.figure
import numpy as np
import pytest

from l2world.eval import metrics
from l2world.eval.diagnose.common import loss
from l2world.eval.findings import findings_markdown
from l2world.eval.metrics import Metric, metric_info, register_metric
from l2world.eval.results import ResultsWriter
from l2world.report.report import report


def _results(path, values: dict, n_envs: int = 3, T: int = 40):
    """A results file of one run on one set: {metric: f(t) -> value} at t = 1..T, k = 1."""
    w = ResultsWriter(path, "run", "train-set", "eval-set", 10, 0)
    t = np.arange(1, T + 1)
    for e in range(n_envs):
        for name, f in values.items():
            w.add(np.full(T, e), False, np.full(T, e), t, 1, name, f(t) * (1 + 0.01 * e))
    return w.commit()


@pytest.fixture
def yscales(monkeypatch):
    """{png name: [y scale of each axis]} of every figure saved."""
    seen = {}
    save = matplotlib.figure.Figure.savefig

    def record(fig, path, *a, **k):
        seen[str(path).rsplit("/", 1)[-1]] = [ax.get_yscale() for ax in fig.axes]
        return save(fig, path, *a, **k)
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    return seen


def test_ssim_is_higher_is_better_in_the_report_the_findings_and_the_diagnostics(tmp_path,
                                                                                yscales):
    """The report drew SSIM as an error (log axis, no direction) while the findings and the
    diagnostics took it as higher-is-better."""
    f = _results(tmp_path / "res" / "r.parquet",
                 {"ssim": lambda t: 1 - 0.5 / np.sqrt(t), "psnr": lambda t: 10 + np.log(t)})
    md = report([f], tmp_path / "rep", metric="ssim").read_text()
    assert yscales["error_vs_context.png"] == ["linear"]
    assert "SSIM of o_{T+1} (higher is better)" in md
    assert loss("ssim", 0.9, 0.8) == pytest.approx(0.1)  # the changed context is worse
    assert "(higher is better)" in "\n".join(findings_markdown([], {}, "ssim"))
    report([f], tmp_path / "rep-mse", metric="psnr")
    assert yscales["error_vs_context.png"] == ["linear"]


def test_restarted_and_unknown_metrics_take_a_meaning():
    assert metric_info("psnr@w10").higher_is_better and metric_info("psnr@w10").unit == "dB"
    unknown = metric_info("my_error")
    assert not unknown.higher_is_better and unknown.label == "my_error"
    assert metrics.copy_last("psnr") == "psnr_copy_last" and metrics.copy_last("ssim") is None
    assert [r.name for r in metrics.references("mse")] == ["mse_copy_last", "mse@w1"]
    assert not metrics.is_curve("bme") and not metrics.is_curve("mse@w10")


def test_a_metric_declared_once_is_picked_drawn_and_tabulated_by_the_report(tmp_path,
                                                                            monkeypatch):
    monkeypatch.setattr(metrics, "_REGISTRY", dict(metrics._REGISTRY))  # undone afterwards
    register_metric(Metric(name="toy_err", label="toy error (lower is better)", rank=-1))
    register_metric(Metric(name="toy_copy", reference_of="toy_err", legend="toy copy-last",
                           style=":"))
    f = _results(tmp_path / "res" / "r.parquet",
                 {"mse": lambda t: 1 / t, "toy_err": lambda t: 2 / t,
                  "toy_copy": lambda t: 3 + 0 * t})
    md = report([f], tmp_path / "rep").read_text()  # no --metric: the toy's rank picks it
    assert "Prediction quality (toy error (lower is better))" in md
    table = [line for line in md.splitlines() if line.startswith("| eval-set | train-set |")]
    assert len(table) == 2  # the toy's table and its reference's
    assert float(table[0].split("|")[4].split(" ± ")[0]) == pytest.approx(2 * 1.01, rel=1e-2)
    assert "Reference: toy copy-last (`toy_copy`)" in md
    assert float(table[1].split("|")[4].split(" ± ")[0]) == pytest.approx(3 * 1.01, rel=1e-2)
