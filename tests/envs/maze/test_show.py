import argparse

import numpy as np
import pytest
from PIL import Image

from l2world.envs.maze.show import add_parser, show_maze

R = 32


def test_show_maze_writes_png_and_gif(tmp_path):
    paths = show_maze(1, tmp_path / "m.png", steps=10, resolution=R, gif=True, frames=3)
    assert paths == [tmp_path / "m.png", tmp_path / "m.gif"]
    png = Image.open(paths[0])
    assert png.size == (2 * R + 2 * R, 2 * R)  # map 2R, then 3 frames in 2 rows of 2 columns
    pixels = np.asarray(png.convert("RGB"))
    assert pixels.std() > 20 and len(np.unique(pixels.reshape(-1, 3), axis=0)) > 20
    gif = Image.open(paths[1])
    assert gif.size == (2 * R, R) and gif.n_frames == 11  # start + 10 steps


def test_show_maze_bad_extension(tmp_path):
    with pytest.raises(ValueError, match=r"out: must end in \.png") as err:
        show_maze(0, tmp_path / "m.jpg", steps=2, resolution=R)
    assert "\n" not in str(err.value)


def test_show_cli(tmp_path, capsys):
    p = argparse.ArgumentParser()
    add_parser(p.add_subparsers(dest="command", required=True))
    out = tmp_path / "c.png"
    a = p.parse_args(["show", "maze", "--seed", "2", "--out", str(out), "--steps", "5",
                      "--resolution", str(R)])
    a.func(a)
    assert Image.open(out).size == (2 * R + 4 * R, 2 * R)
    assert str(out) in capsys.readouterr().out
