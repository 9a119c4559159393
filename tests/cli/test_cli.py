"""Every CLI command on the tiniest inputs, and bad input: one-line error, exit code 2."""

import contextlib
import io
import json
import re
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from l2world.cli import main


def run(*args):
    """``l2world ARGS`` in this process (a subprocess would re-import torch, seconds each):
    exit code and captured output; an exception other than the CLI's own fails the test with
    its traceback, as it would end the command with one."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as e:  # argparse: --help, bad choices
            code = e.code
    return types.SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())


def assert_one_line_error(p, *fragments):
    assert p.returncode == 2, p.stderr
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert len(lines) == 1, p.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    assert main(["generate", "cartpole", "--dataset", "4-envs", "--scale", "0.0005",
                 "--out", str(root / "d4"), "--no-progress"]) == 0
    assert main(["generate", "cartpole", "--dataset", "eval-seen-4envs", "--scale", "0.01",
                 "--out", str(root / "ev"), "--workers", "2", "--no-progress"]) == 0
    assert main(["train", "--dataset", str(root / "d4"), "--preset", "cartpole", "tiny",
                 "--out", str(root / "run"), "--no-progress"]) == 0
    return root


@pytest.mark.slow
def test_pipeline_commands(world, capsys):
    """evaluate writes a results file; report's table is computed from it (T=1 cell: the mean
    over envs of each env's mean t=1 mse)."""
    from l2world.eval.results import read_results

    assert main(["evaluate", "--run", str(world / "run"), "--dataset", str(world / "ev"),
                 "--out", str(world / "res"), "--no-progress"]) == 0
    results = [line.split(": ", 1)[1] for line in capsys.readouterr().out.splitlines()
               if line.startswith("results: ")]
    assert len(results) == 1 and Path(results[0]).is_file()
    assert main(["report", str(world / "res"), "--out", str(world / "rep")]) == 0
    assert capsys.readouterr().out.strip() == (f"report: {world / 'rep' / 'report.md'} and "
                                               f"{world / 'rep' / 'report.html'}")
    md = (world / "rep" / "report.md").read_text()
    assert f"`{results[0]}`" in md
    res = read_results([results[0]])
    first = (res["metric"] == "mse") & (res["t"] == 1) & (res["k"] == 1)  # one-step rows
    envs = np.unique(res["env_id"][first])
    want = np.mean([res["value"][first & (res["env_id"] == e)].mean() for e in envs])
    assert len(envs) == 4
    row = next(l for l in md.splitlines() if l.startswith("| eval-seen-4envs | 4-envs |"))
    assert float(row.split("|")[4].split(" ± ")[0]) == pytest.approx(want, rel=5e-3)


def readme_commands():
    """(subcommand words, options and choices) of each line of README's command-line block."""
    text = (Path(__file__).parents[2] / "README.md").read_text()
    block = text.split("## The command line", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    out = []
    for line in block.splitlines():
        if not line.startswith("l2world "):  # e.g. torchrun's own options
            continue
        words = line.split("#", 1)[0].split()[1:]
        if not words:
            continue
        cmd = words[:2] if words[0] in ("theory", "show", "diagnose") else words[:1]  # their own subparsers
        names = re.findall(r"--[a-z-]+", line.split("#", 1)[0])
        names += [c for group in re.findall(r"\{([^}]*)\}", line) for c in group.split(",")]
        out.append((cmd, names))
    return out


def help_text(capsys, *cmd):
    """--help of cmd, unwrapped (argparse wraps at $COLUMNS, also inside hyphenated names)."""
    with pytest.MonkeyPatch.context() as m, pytest.raises(SystemExit) as exit_:
        m.setenv("COLUMNS", "10000")
        main([*cmd, "--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


OPTIONS = {
    "generate": ["--dataset", "--out", "--scale", "--workers", "--seed", "--resolution",
                 "--envs", "--traj-len", "--frames", "--no-progress"],
    "train": ["--dataset", "--out", "--model", "--preset", "--set", "--max-steps", "--epochs",
              "--threads", "--compile", "--no-progress"],
    "evaluate": ["--run", "--dataset", "--out", "--checkpoint", "--batch-size", "--device",
                 "--restart", "--no-progress"],
    "report": ["--out", "--metric"],
    "demo": ["--out", "--scale", "--eval-scale", "--preset", "--set", "--seed", "--workers",
             "--no-progress"],
    "bench": ["--out", "--steps", "--preset", "--no-compile", "generate", "gsa", "train",
              "maze", "maze-generate"],
}


@pytest.mark.parametrize("cmd", sorted(OPTIONS))
def test_help_lists_the_real_options_of_each_subcommand(cmd, capsys):
    text = help_text(capsys, cmd)
    missing = [o for o in OPTIONS[cmd] if not re.search(rf"(?<![\w-]){o}(?![\w-])", text)]
    assert not missing, (cmd, missing)
    if cmd == "generate":
        from l2world.data.cartpole import SETS
        from l2world.data.maze import SETS as MAZE_SETS
        assert all(name in text for name in [*SETS, *MAZE_SETS])
    if cmd == "train":
        from l2world.run_config import PRESETS
        assert all(name in text for name in PRESETS)


def test_readme_command_lines_use_options_the_parser_has(capsys):
    """Every option and choice the README's command summary shows is one its --help lists."""
    commands = readme_commands()
    assert len(commands) >= 8
    for cmd, names in commands:
        text = help_text(capsys, *cmd)
        missing = [n for n in names if not re.search(rf"(?<![\w-]){n}(?![\w-])", text)]
        assert not missing, (cmd, missing)


def bench_train_json(tmp_path, capsys, *extra):
    out = tmp_path / "b.json"
    assert main(["bench", "train", "--preset", "cartpole", "tiny", "--steps", "2",
                 "--out", str(out), *extra]) == 0
    r = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == r  # printed and written: the same JSON
    assert r["bench"] == "train" and r["steps"] == 2 and r["presets"] == ["cartpole", "tiny"]
    assert r["machine"]["torch"] == torch.__version__
    for mode in ("eager", "compile"):
        if mode in r:  # tokens/s is the batch's tokens over the measured seconds per step
            tokens = r["batch_size"] * (r["seq_len"] - 1)
            assert r[mode]["tokens_per_s"] == pytest.approx(tokens / r[mode]["s_per_step"],
                                                            rel=0.01, abs=1)
    return r


@pytest.mark.slow  # a CLI bench run, 4 s: make test runs it, test-fast leaves it out
def test_bench_train_eager_only(tmp_path, capsys):
    assert "compile" not in bench_train_json(tmp_path, capsys, "--no-compile")


@pytest.mark.slow
def test_bench_train_eager_and_compiled(tmp_path, capsys):
    assert {"eager", "compile"} <= set(bench_train_json(tmp_path, capsys))


def test_unknown_dataset_and_preset_names(world, tmp_path):
    p = run("generate", "cartpole", "--dataset", "5-envs", "--out", tmp_path / "x")
    assert_one_line_error(p, "5-envs", "valid: 1-env, 4-envs")
    p = run("train", "--dataset", world / "d4", "--preset", "huge", "--out", tmp_path / "r")
    assert_one_line_error(p, "huge", "valid: cartpole, cpu, tiny")
    p = run("train", "--dataset", world / "d4", "--set", "dmodel=3", "--out", tmp_path / "r")
    assert_one_line_error(p, "dmodel", "valid:")
    assert not (tmp_path / "r").exists()


def test_corrupt_shard_named(world, tmp_path):
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(world / "ev", bad)
    f = bad / "shard-00000" / "obs.npy"
    f.write_bytes(f.read_bytes()[:-100])
    p = run("evaluate", "--run", world / "run", "--dataset", bad, "--out", tmp_path / "res",
            "--no-progress")
    assert_one_line_error(p, "shard-00000/obs.npy", "truncated or corrupt")
    assert not (tmp_path / "res").exists()


def test_nan_in_data(world, tmp_path):
    import shutil
    from l2world.data.format import sha256_file
    bad = tmp_path / "nan"
    shutil.copytree(world / "d4", bad)
    f = bad / "shard-00000" / "obs.npy"
    a = np.load(f)
    a[:, 3, 1] = np.nan  # every trajectory: the first batch read meets it
    np.save(f, a)
    m = json.loads((bad / "manifest.json").read_text())
    m["shards"][0]["files"]["obs"]["sha256"] = sha256_file(f)
    (bad / "manifest.json").write_text(json.dumps(m))
    p = run("train", "--dataset", bad, "--preset", "cartpole", "tiny", "--out", tmp_path / "r",
            "--no-progress")
    assert_one_line_error(p, "obs.npy", "NaN")
    assert_one_line_error(run("verify", bad, "--no-progress"), "obs.npy", "NaN")


def test_checkpoint_of_another_config(world, tmp_path):
    assert main(["train", "--dataset", str(world / "d4"), "--preset", "cartpole", "tiny",
                 "--set", "d_model=8", "--out", str(tmp_path / "other"), "--no-progress"]) == 0
    p = run("evaluate", "--run", world / "run", "--checkpoint", tmp_path / "other" / "ckpt.pt",
            "--dataset", world / "ev", "--out", tmp_path / "res")
    assert_one_line_error(p, "another model config", "d_model")


def test_existing_dirs_are_not_overwritten(world, tmp_path):
    before = (world / "run" / "ckpt.pt").read_bytes()
    p = run("train", "--dataset", world / "d4", "--preset", "cartpole", "tiny", "--set",
            "lr=0.5", "--out", world / "run")
    assert_one_line_error(p, "different config", "lr")
    assert (world / "run" / "ckpt.pt").read_bytes() == before
    p = run("generate", "cartpole", "--dataset", "4-envs", "--scale", "0.001",
            "--out", world / "d4")
    assert_one_line_error(p, "different dataset", "scale")
    p = run("generate", "cartpole", "--dataset", "4-envs", "--out", world / "run")
    assert_one_line_error(p, "not empty")


def test_missing_dataset_dir(tmp_path):
    p = run("train", "--dataset", tmp_path / "nope", "--out", tmp_path / "r")
    assert_one_line_error(p, "nope", "no such dataset directory")


@pytest.mark.slow
def test_theory_bounds_through_the_main_parser(tmp_path):
    """The report's table and bound checks say what summary.json holds."""
    assert main(["theory", "bounds", "--preset", "tiny", "--out", str(tmp_path / "th"),
                 "--no-progress"]) == 0
    summary = json.loads((tmp_path / "th" / "summary.json").read_text())
    md = (tmp_path / "th" / "report.md").read_text()
    rows = {l.split("|")[1].strip(): [c.strip() for c in l.split("|")[1:-1]]
            for l in md.splitlines() if l.startswith("| E=")}
    assert set(rows) == set(summary["families"])
    for label, fam in summary["families"].items():
        assert rows[label][1] == f"{fam['constants']['alpha']:.2f}"
        assert float(rows[label][4]) == pytest.approx(fam["splits"]["unseen"]["mean_bme"],
                                                      abs=5e-4)
    for check, count in summary["violations"].items():
        assert f"- {check}: {count} violating points" in md
    p = run("theory", "bounds", "--preset", "huge", "--out", tmp_path / "x")
    assert_one_line_error(p, "huge")


@pytest.mark.slow
def test_theory_mode_through_the_main_parser(tmp_path):
    """Each report row's lambda and verdict are mode.json's, and each verdict follows the rule:
    'no ICL' where the prior is nearer than both ER-bayes and EL-bayes, else the nearer one."""
    assert main(["theory", "mode", "--preset", "tiny", "--out", str(tmp_path / "m")]) == 0
    mode = json.loads((tmp_path / "m" / "mode.json").read_text())
    md = (tmp_path / "m" / "report.md").read_text()
    assert mode["models"]
    for name, m in mode["models"].items():
        for split, diag in m["diagnosis"].items():
            d = diag["distance"]
            want = ("no ICL" if d["prior"] < min(d["ER-bayes"], d["EL-bayes"]) else
                    "ER" if d["ER-bayes"] < d["EL-bayes"] else "EL")
            assert diag["verdict"] == want, (name, split, d)
            row = next(l for l in md.splitlines() if l.startswith(f"| {name} | {split} ("))
            cells = [c.strip() for c in row.split("|")[1:-1]]
            assert cells[2] == f"{diag['lambda']:.2f}" and cells[-1] == want


def test_show_maze_through_the_main_parser(tmp_path):
    """A 2R x 2R map plus 8 first-person tiles of R x R in 2 rows; the last tile is the frame
    the renderer gives for the oracle's last pose."""
    from PIL import Image

    from l2world.envs.maze import MazeSamplerConfig, make_textures, sample_task
    from l2world.envs.maze.render import render_frames
    from l2world.envs.maze.show import oracle_rollout

    out = tmp_path / "maze.png"
    assert main(["show", "maze", "--seed", "1", "--out", str(out), "--steps", "20",
                 "--resolution", "32"]) == 0
    sheet = np.asarray(Image.open(out).convert("RGB"))
    assert sheet.shape == (64, 2 * 32 + 4 * 32, 3)
    task = sample_task(MazeSamplerConfig(), seed=1)
    last = oracle_rollout(task, 1, 20)[-1:]
    want = render_frames(task, make_textures(), last, 32)[0]
    np.testing.assert_array_equal(sheet[32 + 16 :, -32:], want[16:])  # below the tile's label
    p = run("show", "maze", "--seed", "1", "--out", tmp_path / "maze.jpg")
    assert_one_line_error(p, "must end in .png")


def test_generate_maze_through_the_main_parser(tmp_path):
    out = tmp_path / "mz"
    assert main(["generate", "maze", "--dataset", "cpu-few-s", "--scale", "0.01", "--out",
                 str(out), "--no-progress"]) == 0
    assert json.loads((out / "manifest.json").read_text())["kind"] == "maze"
    p = run("generate", "maze", "--dataset", "maze-5", "--out", tmp_path / "x")
    assert_one_line_error(p, "maze-5", "valid")


def test_generate_custom_maze_set_from_sizes(tmp_path):
    out = tmp_path / "c"
    assert main(["generate", "maze", "--envs", "2", "--traj-len", "20", "--frames", "80",
                 "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["name"] == "custom-e2-n15-l20-f80" and m["config"]["n_frames"] == 80
    p = run("generate", "maze", "--envs", "2", "--out", tmp_path / "x")
    assert_one_line_error(p, "--traj-len")
