"""Every CLI command on the tiniest inputs, and bad input: one-line error, exit code 2."""

import json
import subprocess
import sys

import numpy as np
import pytest

from l2world.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "l2world.cli", *map(str, args)],
                          capture_output=True, text=True)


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


def test_pipeline_commands(world, capsys):
    assert main(["evaluate", "--run", str(world / "run"), "--dataset", str(world / "ev"),
                 "--out", str(world / "res"), "--no-progress"]) == 0
    assert main(["report", str(world / "res"), "--out", str(world / "rep")]) == 0
    assert (world / "rep" / "report.md").exists()
    assert "report:" in capsys.readouterr().out


def test_help_lists_options_and_names():
    p = run("generate", "--help")
    assert p.returncode == 0 and "--workers" in p.stdout and "8k-envs-scope12" in p.stdout
    p = run("train", "--help")
    assert "--preset" in p.stdout and "cpu" in p.stdout and "tiny" in p.stdout
    for cmd in ("evaluate", "report", "demo", "bench"):
        assert run(cmd, "--help").returncode == 0


def test_bench_train_writes_json(tmp_path):
    out = tmp_path / "b.json"
    assert main(["bench", "train", "--preset", "cartpole", "tiny", "--steps", "2",
                 "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["eager"]["tokens_per_s"] > 0 and "cpu" in r["machine"]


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
    p = run("evaluate", "--run", world / "run", "--dataset", bad, "--out", tmp_path / "res")
    assert_one_line_error(p, "shard-00000/obs.npy", "checksum mismatch")
    assert not (tmp_path / "res").exists()


def test_nan_in_data(world, tmp_path):
    import shutil
    from l2world.data.format import sha256_file
    bad = tmp_path / "nan"
    shutil.copytree(world / "d4", bad)
    f = bad / "shard-00000" / "obs.npy"
    a = np.load(f)
    a[0, 3, 1] = np.nan
    np.save(f, a)
    m = json.loads((bad / "manifest.json").read_text())
    m["shards"][0]["files"]["obs"]["sha256"] = sha256_file(f)
    (bad / "manifest.json").write_text(json.dumps(m))
    p = run("train", "--dataset", bad, "--preset", "cartpole", "tiny", "--out", tmp_path / "r")
    assert_one_line_error(p, "obs.npy", "NaN")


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


def test_theory_bounds_through_the_main_parser(tmp_path):
    assert main(["theory", "bounds", "--preset", "tiny", "--out", str(tmp_path / "th"),
                 "--no-progress"]) == 0
    summary = json.loads((tmp_path / "th" / "summary.json").read_text())
    assert summary and (tmp_path / "th" / "report.md").exists()
    p = run("theory", "bounds", "--preset", "huge", "--out", tmp_path / "x")
    assert_one_line_error(p, "huge")


def test_theory_mode_through_the_main_parser(tmp_path):
    assert main(["theory", "mode", "--preset", "tiny", "--out", str(tmp_path / "m")]) == 0
    assert json.loads((tmp_path / "m" / "mode.json").read_text())


def test_show_maze_through_the_main_parser(tmp_path):
    out = tmp_path / "maze.png"
    assert main(["show", "maze", "--seed", "1", "--out", str(out), "--steps", "20",
                 "--resolution", "32"]) == 0
    assert out.stat().st_size > 2000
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
    assert m["name"] == "custom-e2-l20-f80" and m["config"]["n_frames"] == 80
    p = run("generate", "maze", "--envs", "2", "--out", tmp_path / "x")
    assert_one_line_error(p, "--traj-len")
