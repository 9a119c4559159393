"""The report as one self-contained HTML page (``OUT/report.html``), built from result files
alone: the Markdown report's text, tables and figures, the prediction strips found in the
results directories (``l2world strips --out RESULTS``), and every evaluated run's config and
command (from the evaluation's JSON sidecar, whose checkpoint path leads to the run's
``config.json``). Images are embedded as base64 data URIs, so the page opens alone, anywhere.

The train command is rebuilt from the resolved config (the runs do not store their literal
command line): the preset closest to it and ``--set`` of every value that differs from it,
which builds the same config (tests/report).
"""

from __future__ import annotations

import base64
import html
import json
import re
import shlex
from dataclasses import asdict
from pathlib import Path

import markdown

from l2world.data.format import read_json

MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".svg": "image/svg+xml"}
RESULT_SUFFIXES = (".csv.gz", ".parquet")

CSS = """
body { font: 15px/1.45 system-ui, sans-serif; max-width: 1200px; margin: 2em auto;
       padding: 0 1em; color: #1d1d1f; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ddd; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; margin: 1em 0; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: left; }
th { background: #f3f3f3; } tr:nth-child(even) td { background: #fafafa; }
img { max-width: 100%; } img.strip { image-rendering: pixelated; }
img[alt^="k = "] { width: 49.5%; }
pre { background: #f6f8fa; padding: .7em; overflow-x: auto; font-size: 12px; }
code { background: #f3f3f3; padding: 0 .2em; } pre code { background: none; padding: 0; }
details { margin: .5em 0 1em; } summary { cursor: pointer; }
.note { color: #666; font-style: italic; }
"""


def data_uri(path: Path) -> str:
    mime = MIME.get(path.suffix.lower(), "application/octet-stream")
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _embed_images(body: str, root: Path) -> str:
    """Replace every <img src="FILE"> with its data URI; a missing file becomes a note (a
    figure that was not drawn, e.g. no unseen env with a BME)."""
    def sub(m):
        src = html.unescape(m.group(2))
        if src.startswith("data:"):
            return m.group(0)
        path = root / src
        if not path.is_file():
            alt = re.search(r'alt="([^"]*)"', m.group(0))
            return f'<span class="note">(figure {alt.group(1) if alt else src} not drawn: ' \
                   'no data for it)</span>'
        return f'{m.group(1)}{data_uri(path)}{m.group(3)}'
    return re.sub(r'(<img\b[^>]*?\bsrc=")([^"]+)("[^>]*>)', sub, body)


def sidecar(results_file: Path) -> Path | None:
    """The evaluation's JSON sidecar of a results file (``<run>__<dataset>.json``)."""
    name = results_file.name
    for suf in RESULT_SUFFIXES:
        if name.endswith(suf):
            path = results_file.with_name(name[:-len(suf)] + ".json")
            return path if path.is_file() else None
    return None


def run_dir(checkpoint_path: str) -> Path | None:
    """The run directory holding a checkpoint (``RUN/ckpt.pt`` or ``RUN/snapshots/x.pt``)."""
    for d in list(Path(checkpoint_path).parents)[:2]:
        if (d / "config.json").is_file():
            return d
    return None


def _set_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float, str)):
        return str(v) if not isinstance(v, float) else repr(v)
    return json.dumps(v)


def train_command(meta: dict, run: Path) -> str:
    """An ``l2world train`` command that builds this run's resolved config: the single preset
    closest to it, then ``--set`` of every value that differs from that preset."""
    from l2world.run_config import build_run_config, preset_names
    cfg = meta["run"]

    def changes(preset):
        base = build_run_config(cfg["model_name"], [preset]).to_dict()
        return [f"{sec}.{k}={_set_value(v)}" for sec, d in cfg.items() if isinstance(d, dict)
                for k, v in d.items() if base.get(sec, {}).get(k) != v]
    preset, sets = min(((p, changes(p)) for p in preset_names(cfg["model_name"])),
                       key=lambda ps: len(ps[1]))
    args = ["l2world", "train", "--dataset", meta["dataset"]["path"], "--out", str(run),
            "--model", cfg["model_name"], "--preset", preset] + (["--set", *sets] if sets else [])
    return shlex.join(args)


EVAL_FLAGS = {"contexts": "--contexts", "horizons": "--horizons", "restarts": "--restart",
              "restart_t_min": "--restart-from", "restart_stride": "--restart-stride",
              "seed": "--seed", "batch_size": "--batch-size", "max_bytes": "--max-bytes"}


def evaluate_command(info: dict, run: Path, results_dir: Path) -> tuple[str, dict]:
    """(the ``l2world evaluate`` command of an evaluation's sidecar, its settings that differ
    from the defaults and have no command-line flag: set through the Python API)."""
    from l2world.eval.evaluate import EvalConfig
    args = ["l2world", "evaluate", "--run", str(run), "--dataset", info["dataset_path"],
            "--out", str(results_dir)]
    ckpt = Path(info["checkpoint"]["path"])
    if ckpt != run / "ckpt.pt":
        args += ["--checkpoint", str(ckpt)]
    cfg = info.get("config", {"restarts": info.get("restarts", [])})
    default = asdict(EvalConfig())
    changed = {k: v for k, v in cfg.items()
               if k in default and v != (list(default[k]) if isinstance(default[k], tuple)
                                         else default[k])}
    for key, value in changed.items():
        if key in EVAL_FLAGS:
            args += [EVAL_FLAGS[key], *map(str, value if isinstance(value, list) else [value])]
    return shlex.join(args), {k: v for k, v in changed.items() if k not in EVAL_FLAGS}


def _pre(text: str) -> str:
    return f"<pre><code>{html.escape(text)}</code></pre>"


def runs_section(files) -> str:
    """Every evaluated run once: its command and resolved config; then every evaluation."""
    runs: dict[Path, dict] = {}
    evals, missing = [], []
    for f in files:
        side = sidecar(Path(f))
        info = read_json(side) if side else {}
        ckpt = (info.get("checkpoint") or {}).get("path")
        run = run_dir(ckpt) if ckpt else None  # None: no sidecar, or not an evaluation's
        if run is None:
            missing.append(str(f))
            continue
        runs.setdefault(run, read_json(run / "config.json"))
        evals.append((info, run, Path(f).parent))
    out = ['<h2 id="runs">Runs</h2>']
    for run, meta in runs.items():
        out += [f"<h3>{html.escape(run.name)}</h3>",
                f"<p>model <code>{html.escape(meta['run']['model_name'])}</code>, trained on "
                f"<code>{html.escape(meta['dataset']['name'])}</code>; run directory "
                f"<code>{html.escape(str(run))}</code></p>",
                _pre(train_command(meta, run)),
                "<details><summary>config.json</summary>",
                _pre(json.dumps(meta, indent=1)), "</details>"]
    out.append('<h2 id="evaluations">Evaluations</h2>')
    if evals:
        out.append("<table><tr><th>run</th><th>dataset</th><th>checkpoint step</th>"
                   "<th>trajectories</th><th>seconds</th><th>command</th></tr>")
        for info, run, res_dir in evals:
            cells = [run.name, info["dataset"], info["checkpoint"].get("step"),
                     info.get("n_trajectories"), info.get("seconds")]
            cmd, api = evaluate_command(info, run, res_dir)
            extra = (" <span class=\"note\">(and, through the Python API: "
                     + html.escape(", ".join(f"{k}={v}" for k, v in api.items())) + ")</span>"
                     if api else "")
            out.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells)
                       + f"<td><code>{html.escape(cmd)}</code>{extra}</td></tr>")
        out.append("</table>")
    if missing:
        out.append('<p class="note">No run found for (sidecar or run directory missing): '
                   + ", ".join(f"<code>{html.escape(m)}</code>" for m in missing) + "</p>")
    return "\n".join(out)


def strip_files(results) -> list[Path]:
    """The ``strips__*.json`` in the results directories (or beside the results files) and
    one level below them."""
    dirs = dict.fromkeys((p if p.is_dir() else p.parent).resolve() for p in map(Path, results))
    found = dict.fromkeys(f for d in dirs for pat in ("strips__*.json", "*/strips__*.json")
                          for f in sorted(d.glob(pat)))
    return list(found)


def strips_section(paths) -> str:
    out = ['<h2 id="strips">Prediction strips</h2>']
    if not paths:
        out.append('<p class="note">None in the results directories (make them with '
                   "<code>l2world strips --run RUN... --dataset EVALDIR --out RESULTS</code>)."
                   "</p>")
    for path in paths:
        s = read_json(path)
        runs = ", ".join(r["name"] for r in s["runs"])
        how = (f"the {len(s['cases'])} with the lowest mean PSNR of {s['searched']} searched "
               "(the worst cases)" if s["config"]["pick"] == "worst" else
               f"the first {len(s['cases'])}")
        out += [f"<h3>{html.escape(s['dataset'])}: {html.escape(runs)}</h3>",
                f"<p>Ground truth (top row of each block) against each model's autoregressive "
                f"predictions of o<sub>T+1</sub> .. o<sub>T+{s['k']}</sub> (its own predictions "
                f"fed back, true actions) after a context of T = {', '.join(map(str, s['t']))} "
                f"steps; PSNR (dB) under each frame. Trajectories: {html.escape(how)}.</p>",
                _pre(s["command"])]
        for key, alt in (("png", "strips"), ("gif", "strips animated over k")):
            f = path.parent / s[key]
            out.append(f'<p><img class="strip" alt="{alt}" src="{data_uri(f)}"></p>'
                       if f.is_file() else f'<p class="note">{html.escape(str(f))} is missing</p>')
    return "\n".join(out)


def write_html(out: Path, md_text: str, results, files) -> Path:
    """``out/report.html`` from the Markdown report (its figures from ``out``), the strips in
    the ``results`` directories and the runs behind ``files``."""
    body = markdown.markdown(md_text, extensions=["tables", "toc", "md_in_html"])
    body = _embed_images(body, out)
    title = re.search(r"<h1[^>]*>(.*?)</h1>", body)
    page = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
            f"<title>{title.group(1) if title else 'l2world report'}</title>",
            f"<style>{CSS}</style></head><body>", '<section id="results">', body, "</section>",
            '<section id="strips-section">', strips_section(strip_files(results)), "</section>",
            '<section id="runs-section">', runs_section(files), "</section>", "</body></html>"]
    path = out / "report.html"
    path.write_text("\n".join(page))
    return path
