"""Figures and report sections of ``l2world diagnose`` results, from the JSON result files
alone. Each diagnostic draws and tabulates its own results (its ``plot`` and ``table`` in the
registry, ``eval.diagnose.registry``); here: ``draw_result`` draws one result's figure beside
it (the diagnose command), and ``sections`` finds the results in the report's results
directories (and one level below) and gives one Markdown section per diagnostic, with its
figures, table and commands.
"""

from __future__ import annotations

import json
from pathlib import Path

from l2world.data.format import read_json
from l2world.eval.findings import read_roles
from l2world.report.labels import labels_of


def find_results(results) -> list[Path]:
    """The ``diagnose-*__*.json`` in the results directories (or beside the results files)
    and one level below."""
    dirs = dict.fromkeys((p if p.is_dir() else p.parent).resolve() for p in map(Path, results))
    return list(dict.fromkeys(f for d in dirs for pat in ("diagnose-*__*.json",
                                                          "*/diagnose-*__*.json")
                              for f in sorted(d.glob(pat))))


def figures(d, results, out: Path, stem: str) -> list[str]:
    """Draw the figures of results of diagnostic ``d`` into out; their file names."""
    if d.combined:
        d.plot(results, out / f"{stem}.png")
        return [f"{stem}.png"]
    names = [f"{stem}.png" if len(results) == 1 else f"{stem}_{i}.png"
             for i in range(len(results))]
    for r, name in zip(results, names):
        d.plot(r, out / name)
    return names


def draw_result(path: Path) -> list[Path]:
    """The figure(s) of one diagnose result, beside it (``<result stem>.png``)."""
    from l2world.eval.diagnose.registry import diagnostics
    path = Path(path)
    r = read_json(path)
    d = diagnostics()[r["diagnostic"]]
    return [path.parent / n for n in figures(d, [r], path.parent, path.stem)]


def sections(results, out: Path) -> list[str]:
    """Markdown: one section per diagnostic found in the results directories (figures
    drawn into out); [] when there are none."""
    files = find_results(results)
    if not files:  # no diagnostics: the registry (and torch with it) is not loaded
        return []
    from l2world.eval.diagnose.registry import diagnostics
    registry = diagnostics()
    found: dict[str, list] = {}
    labels = labels_of(read_roles(results))  # the maze demo's sets by role
    for f in files:
        r = read_json(f)
        if "dataset" in r:
            r["dataset"] = labels.set(r["dataset"])
        if r.get("diagnostic") in registry:
            found.setdefault(r["diagnostic"], []).append(r)
    if not found:
        return []
    md = ["## Diagnostics", "",
          "From `l2world diagnose WHAT` result files (docs/diagnostics.md); every interval is "
          "a 95% t-interval over environments of each environment's mean.", ""]
    for name, d in registry.items():
        if name not in found:
            continue
        rs = found[name]
        names = figures(d, rs, out, f"diagnose_{name}")
        md += [f"## Diagnostic: {name}", "", f"**{d.title}.** {d.about}", "",
               " ".join(f"![{name}]({n})" for n in names), "", *d.table(rs), "",
               "Commands:", "", "```", *dict.fromkeys(r["command"] or "(Python API: " +
                                                        json.dumps(r["config"]) + ")"
                                                        for r in rs), "```", ""]
    return md
