"""``batch.uris``: plain paths and fsspec URIs give the same listing and bytes; a missing folder
and a scheme whose package is not installed are clear errors."""

from __future__ import annotations

import pytest

from batch import uris


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "b.OBJ").write_bytes(b"b")
    (tmp_path / "a.off").write_bytes(b"a")
    (tmp_path / "notes.txt").write_text("no")
    (tmp_path / "sub" / "c.ply").write_bytes(b"c")
    return tmp_path


def test_plain_paths(folder):
    sfx = (".obj", ".off", ".ply")
    assert uris.list_files(str(folder), sfx) == [str(folder / "a.off"), str(folder / "b.OBJ")]
    assert uris.list_files(str(folder), sfx, recursive=True)[-1] == str(folder / "sub" / "c.ply")
    assert uris.read_bytes(str(folder / "a.off")) == b"a"
    with uris.local_copy(str(folder / "a.off")) as p:
        assert p == str(folder / "a.off")
    assert uris.join(str(folder), "x.npz") == str(folder / "x.npz")
    assert not uris.is_uri(str(folder)) and uris.name_of(str(folder / "a.off")) == "a.off"


def test_file_uris_through_fsspec(folder, tmp_path):
    pytest.importorskip("fsspec")
    base = f"file://{folder}"
    sfx = (".obj", ".off", ".ply")
    assert uris.list_files(base, sfx, recursive=True) == [
        f"{base}/a.off", f"{base}/b.OBJ", f"{base}/sub/c.ply"]
    assert uris.read_bytes(f"{base}/sub/c.ply") == b"c" and uris.exists(f"{base}/a.off")
    with uris.local_copy(f"{base}/b.OBJ") as p:
        assert p != str(folder / "b.OBJ") and p.endswith("b.OBJ") and open(p, "rb").read() == b"b"
    uris.write_text(f"{base}/out.json", "{}")
    uris.put_file(str(folder / "a.off"), f"{base}/copy.off")
    assert (folder / "out.json").read_text() == "{}" and (folder / "copy.off").read_bytes() == b"a"
    assert uris.join(base, "x") == f"{base}/x"


def test_bad_locations(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere: no such folder"):
        uris.list_files(str(tmp_path / "nowhere"), (".obj",))
    pytest.importorskip("fsspec")
    with pytest.raises(FileNotFoundError, match="no such folder"):
        uris.list_files(f"file://{tmp_path}/nowhere", (".obj",))
    with pytest.raises(ValueError, match="nosuchscheme://x"):
        uris.read_bytes("nosuchscheme://x/y.obj")
