import numpy as np
import pytest

from l2world.envs.maze.textures import MIN_DISTANCE, make_textures


def test_count_shape_dtype_and_read_only():
    tex = make_textures()
    assert tex.shape == (96, 64, 64, 3) and tex.dtype == np.uint8
    assert not tex.flags.writeable
    assert make_textures(n=87, size=32, seed=1).shape == (87, 32, 32, 3)


def test_deterministic_and_seed_dependent():
    a = make_textures(n=16, size=32, seed=7)
    make_textures.cache_clear()
    b = make_textures(n=16, size=32, seed=7)
    assert a is not b and np.array_equal(a, b)
    assert not np.array_equal(a, make_textures(n=16, size=32, seed=8))


def test_pairwise_distinct_and_not_flat():
    tex = make_textures().astype(np.int16)
    diff = np.abs(tex[:, None] - tex[None]).mean(axis=(2, 3, 4))
    np.fill_diagonal(diff, np.inf)
    assert diff.min() >= MIN_DISTANCE
    assert (tex.std(axis=(1, 2)).max(axis=1) > 5).all()  # every texture has a pattern


def test_built_once_per_arguments():
    """Envs share one read-only texture set per (n, size, seed) instead of rebuilding it (a
    behaviour; how long a build takes is not asserted, speed belongs in benchmarks)."""
    make_textures.cache_clear()
    a = make_textures(n=8, size=16, seed=3)
    assert make_textures(n=8, size=16, seed=3) is a
    assert make_textures.cache_info().misses == 1 and make_textures.cache_info().hits == 1
    assert make_textures(n=8, size=16, seed=4) is not a
    with pytest.raises(ValueError, match="read-only"):
        a[0, 0, 0, 0] = 0  # shared, so no env may change another's textures
