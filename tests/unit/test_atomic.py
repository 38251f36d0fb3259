"""solvers.io.atomic: a file is either the old one or the whole new one, and nothing is left beside it."""

import os
import stat

import pytest

from solvers.io.atomic import temporary_folder_beside, write_atomically


def test_a_write_replaces_the_file_whole_and_leaves_nothing_beside_it(tmp_path):
    dest = tmp_path / "sub" / "r.json"
    seen = []

    def write(tmp):
        seen.append(tmp)
        assert tmp.parent == dest.parent and tmp.name.startswith(".r.") and tmp.name.endswith(".part.json")
        tmp.write_text("new")
        return 7

    assert write_atomically(dest, write) == 7
    assert dest.read_text() == "new" and stat.S_IMODE(dest.stat().st_mode) == 0o644
    assert sorted(p.name for p in dest.parent.iterdir()) == ["r.json"]
    assert not seen[0].exists()


def test_a_failed_write_keeps_the_old_file(tmp_path):
    dest = tmp_path / "texture.png"
    dest.write_bytes(b"old")

    def write(tmp):
        tmp.write_bytes(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomically(dest, write)
    assert dest.read_bytes() == b"old" and sorted(os.listdir(tmp_path)) == ["texture.png"]


def test_mode_none_keeps_the_writers_permissions(tmp_path):
    dest = tmp_path / "track.npz"
    write_atomically(dest, lambda tmp: tmp.write_bytes(b"x"), mode=None)
    assert stat.S_IMODE(dest.stat().st_mode) == 0o600  # mkstemp's


def test_a_temporary_folder_is_removed_with_what_is_left_in_it(tmp_path):
    out = tmp_path / "new" / "x.mp4"
    with temporary_folder_beside(out) as tmp:
        assert tmp.parent == out.parent and tmp.name.startswith(".x.mp4.") and tmp.name.endswith(".part")
        (tmp / "video_0001-0006.mp4").write_bytes(b"v")
        (tmp / "frames").mkdir()
        os.replace(tmp / "video_0001-0006.mp4", out)
    assert out.read_bytes() == b"v" and sorted(os.listdir(out.parent)) == ["x.mp4"]
