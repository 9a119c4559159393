"""What every metric in a results file means, declared once: its direction (higher or lower is
better), the labels it is drawn and tabulated with, its unit, whether the report may pick it by
default, and the reference lines drawn beside it. Evaluation, the findings, the diagnostics and
the report read it from here (``metric_info(name)``); none of them names a metric's meaning itself.

Adding a metric is one ``register_metric(Metric(...))``: below for the built-in ones, or in the
module that produces it (a model's ``errors`` may write any name; an unregistered one is an
error metric, lower is better, labelled by its name). A reference line is a metric of its own
with ``reference_of`` set: the report draws it with that metric when the results hold it.
Restarted rows (``<m>@w<W>``, the horizon control) take the meaning of ``<m>``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True, kw_only=True)
class Metric:
    name: str
    label: str = ""  # y label of the one-step figure (empty: the name)
    k_label: str | None = None  # y label of the k-step figure of o_(T+k) (None: ``label``)
    higher_is_better: bool = False  # PSNR, SSIM; errors: False (their figures use a log axis)
    unit: str = ""  # how a difference is printed ("dB"; empty: the metric's name)
    about: str = ""  # the report's sentence on the one-step figure (empty: from the label)
    rank: int | None = None  # the report's and diagnostics' default pick, lowest first
    per_env: bool = False  # one row per environment (t = -1), not a curve over T
    reference_of: str | None = None  # drawn as a reference line with this metric
    legend: str = ""  # the reference line's legend entry
    style: str | tuple = "-"  # its matplotlib line style
    grey: str | None = None  # a data reference (the same for every model): once per panel, grey
    copy_last: bool = False  # the copy-last baseline of ``reference_of`` (findings 2)

    @property
    def sign(self) -> float:
        """+1 where higher is better, else -1: sign * (a - b) > 0 means a is better."""
        return 1.0 if self.higher_is_better else -1.0

    def loss(self, intact, changed):
        """How much worse ``changed`` is than ``intact`` (positive = worse)."""
        return self.sign * (intact - changed)


_REGISTRY: dict[str, Metric] = {}


def register_metric(m: Metric) -> Metric:
    """Declare a metric (a second declaration of a name replaces the first)."""
    if not m.label:
        m = replace(m, label=m.name)
    _REGISTRY[m.name] = m
    return m


def base_name(name: str) -> str:
    """The metric of a restarted row: ``psnr@w10`` -> ``psnr``."""
    return name.split("@", 1)[0]


def metric_info(name: str) -> Metric:
    """The declaration of ``name`` (or of its base, for ``<m>@w<W>``; a plain error metric
    labelled by its name where none is registered)."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    return _REGISTRY.get(base_name(name)) or Metric(name=name, label=name)


def registered() -> list[Metric]:
    """Every declared metric, in the order of declaration."""
    return list(_REGISTRY.values())


def ranked(names=None) -> list[str]:
    """The metrics with a default rank, best first (only those among ``names`` if given)."""
    found = sorted((m for m in _REGISTRY.values() if m.rank is not None), key=lambda m: m.rank)
    return [m.name for m in found if names is None or m.name in names]


def is_curve(name: str) -> bool:
    """A metric over T that the report or a diagnostic may pick (not per-env, not restarted)."""
    return "@" not in name and not metric_info(name).per_env


def references(of: str, data: bool = False) -> list[Metric]:
    """The reference lines of metric ``of``: drawn per model, or (``data``) once per panel."""
    return [m for m in _REGISTRY.values()
            if m.reference_of == of and (m.grey is not None) == data]


def copy_last(of: str) -> str | None:
    """The copy-last reference of ``of``, if it has one."""
    return next((m.name for m in _REGISTRY.values() if m.reference_of == of and m.copy_last),
                None)


for _m in (
    # models' one-step and k-step metrics (models/world_model.py, models/image.py)
    Metric(name="psnr", label="one-step PSNR of o_{T+1} (dB, peak 1; higher is better)",
           k_label="PSNR of o_{T+k} (dB, peak 1; higher is better)", higher_is_better=True,
           unit="dB", rank=0),
    Metric(name="mse", label="one-step error (normalised MSE)",
           k_label="error of o_{T+k} (normalised MSE)", rank=1,
           about="One-step prediction error of o_{T+1} (MSE in normalised units, "
                 "docs/metrics.md)"),
    Metric(name="latent_mse", label="one-step latent MSE (against the VAE's encoding)", rank=2),
    Metric(name="tv", label="TV to the true next-state distribution", rank=3),  # theory lab
    Metric(name="ssim", label="one-step SSIM of o_{T+1} (higher is better)",
           higher_is_better=True),
    Metric(name="pixel_mse", label="one-step pixel MSE of o_{T+1}"),
    Metric(name="bme", label="best-matching error (normalised MSE)", per_env=True),
    # references drawn with a metric, in the model's colour: copying the last frame, the model
    # restarted at every step (T = 1), the VAE's reconstruction ceiling
    Metric(name="psnr_copy_last", higher_is_better=True, unit="dB", reference_of="psnr",
           legend="copy last frame", style=":", copy_last=True),
    Metric(name="psnr@w1", higher_is_better=True, unit="dB", reference_of="psnr",
           legend="model at T=1", style="--"),
    Metric(name="psnr_vae", higher_is_better=True, unit="dB", reference_of="psnr",
           legend="VAE ceiling", style="-."),
    Metric(name="mse_copy_last", reference_of="mse", legend="copy last frame", style=":",
           copy_last=True),
    Metric(name="mse@w1", reference_of="mse", legend="model at T=1", style="--"),
    # the data's copy-last on top-down frame sets (eval.references.frame_references)
    Metric(name="pixel_mse_copy_last", reference_of="pixel_mse", legend="copy last frame",
           style=":", grey="0.75", copy_last=True),
    Metric(name="recall_lag", label="steps back to the recalled step (-1: none)"),
):
    register_metric(_m)

# reference learners from the data alone (eval.references): on top-down raw sets in mse, on
# top-down frame sets in pixel_mse and psnr; (name suffix, legend, line style, grey)
_LEARNERS = (("ideal_w1", "ideal learner, memory 1", (0, (1, 1)), "0.65"),
             ("ideal_w10", "ideal, memory 10", (0, (3, 1)), "0.5"),
             ("ideal_w100", "ideal, memory 100", (0, (6, 2)), "0.35"),
             ("ideal_all", "ideal, all memory", "-", "0.2"),
             ("recall", "recall learner", "-.", "0.45"))
for _of in ("mse", "pixel_mse", "psnr"):
    _info = _REGISTRY[_of]
    for _suffix, _legend, _style, _grey in _LEARNERS:
        register_metric(Metric(name=f"{_of}_{_suffix}", reference_of=_of, legend=_legend,
                               style=_style, grey=_grey, unit=_info.unit,
                               higher_is_better=_info.higher_is_better))
