"""atomic.atomic_write: the one helper behind every checkpoint and config the package writes."""

import pytest

from l2world.atomic import atomic_write


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "ckpt.pt"
    atomic_write(path, lambda tmp: tmp.write_text("old"))
    seen = []

    def broken(tmp):
        seen.append(tmp)
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, broken)
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]
    assert seen[0].parent == tmp_path and seen[0].suffix == ".pt"  # writers that read the suffix
    atomic_write(path, lambda tmp: tmp.write_text("new"))
    assert path.read_text() == "new" and len(list(tmp_path.iterdir())) == 1
