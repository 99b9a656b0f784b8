"""Contract tests of every GalleryStore backend (same tests, parametrised fixture)."""

from __future__ import annotations

import numpy as np
import pytest

from service.errors import (
    BadParameterError,
    ConflictError,
    GalleryNotFoundError,
    ShapeNotFoundError,
)
from service.gallery import GalleryStore, SQLiteGalleryStore
from service.gallery.base import check_filter, matches

DIM = 8


def _open(kind: str, path):
    if kind == "sqlite":
        return SQLiteGalleryStore(path / "g.sqlite3")
    from service.gallery.qdrant import QdrantGalleryStore

    return QdrantGalleryStore(path=path / "qdrant")


@pytest.fixture(params=["sqlite", "qdrant"])
def store(request, tmp_path):
    s = _open(request.param, tmp_path)
    s.kind = request.param
    s.tmp = tmp_path
    yield s
    s.close()


def _basis(i: int) -> list[float]:
    v = np.zeros(DIM)
    v[i % DIM] = 1.0
    return v.tolist()


def test_protocol(store):
    assert isinstance(store, GalleryStore)


def test_create_list_delete_gallery(store):
    info = store.create_gallery("g1", DIM, "emb")
    assert (info.name, info.dim, info.model, info.count) == ("g1", DIM, "emb", 0)
    store.create_gallery("g0", 4)
    assert [g.name for g in store.list_galleries()] == ["g0", "g1"]
    with pytest.raises(ConflictError):
        store.create_gallery("g1", DIM)
    store.delete_gallery("g1")
    assert [g.name for g in store.list_galleries()] == ["g0"]
    with pytest.raises(GalleryNotFoundError):
        store.get_gallery("g1")
    with pytest.raises(GalleryNotFoundError):
        store.delete_gallery("g1")


@pytest.mark.parametrize("bad", ["", "a b", "../x", "x" * 65, "-a"])
def test_bad_gallery_name(store, bad):
    with pytest.raises(BadParameterError):
        store.create_gallery(bad, DIM)


def test_add_get_delete_shape(store):
    store.create_gallery("g", DIM)
    store.add("g", "a", [2.0] + [0.0] * (DIM - 1), {"class": "chair", "n": 3})
    s = store.get("g", "a")
    assert s.id == "a" and s.metadata == {"class": "chair", "n": 3}
    np.testing.assert_allclose(s.embedding, _basis(0), atol=1e-6)  # stored normalised
    assert store.get_gallery("g").count == 1
    store.add("g", "a", _basis(1), {"class": "table"})  # upsert replaces
    assert store.get_gallery("g").count == 1
    assert store.get("g", "a").metadata == {"class": "table"}
    store.delete("g", "a")
    with pytest.raises(ShapeNotFoundError):
        store.get("g", "a")
    with pytest.raises(ShapeNotFoundError):
        store.delete("g", "a")
    with pytest.raises(GalleryNotFoundError):
        store.add("nope", "a", _basis(0))


@pytest.mark.parametrize("sid", ["", "a/b", "x" * 257, "tab\there"])
def test_bad_shape_id(store, sid):
    store.create_gallery("g", DIM)
    with pytest.raises(BadParameterError):
        store.add("g", sid, _basis(0))


@pytest.mark.parametrize("emb", [[1.0] * (DIM - 1), [0.0] * DIM, [float("nan")] * DIM])
def test_bad_embedding(store, emb):
    store.create_gallery("g", DIM)
    with pytest.raises(BadParameterError):
        store.add("g", "a", emb)


def test_search_order_scores_and_k(store):
    store.create_gallery("g", DIM)
    rng = np.random.default_rng(0)
    vecs = rng.normal(size=(40, DIM))
    n = store.add_many("g", [(f"s{i}", vecs[i].tolist(), {"i": i}) for i in range(40)])
    assert n == 40
    q = rng.normal(size=DIM)
    hits = store.search("g", q.tolist(), k=5)
    unit = vecs / np.linalg.norm(vecs, axis=1, keepdims=True)
    ref = unit @ (q / np.linalg.norm(q))
    want = np.argsort(-ref)[:5]
    assert [h.id for h in hits] == [f"s{i}" for i in want]
    np.testing.assert_allclose([h.score for h in hits], ref[want], atol=1e-5)
    assert hits[0].metadata == {"i": int(want[0])}
    assert len(store.search("g", q.tolist(), k=100)) == 40
    assert store.search("g", q.tolist(), k=0) == []


def test_search_filter(store):
    store.create_gallery("g", DIM)
    items = [(f"s{i}", _basis(i), {"class": ["a", "b", "c"][i % 3], "even": i % 2 == 0})
             for i in range(12)]
    store.add_many("g", items)
    hits = store.search("g", _basis(0), k=12, filter={"class": "b"})
    assert sorted(h.id for h in hits) == sorted(f"s{i}" for i in range(12) if i % 3 == 1)
    hits = store.search("g", _basis(0), k=12, filter={"class": ["a", "c"], "even": True})
    assert sorted(h.id for h in hits) == sorted(
        f"s{i}" for i in range(12) if i % 3 != 1 and i % 2 == 0)
    assert store.search("g", _basis(0), k=5, filter={"class": "zzz"}) == []
    with pytest.raises(BadParameterError):
        store.search("g", _basis(0), k=5, filter={"x": 1.5})


def test_delete_keeps_others_searchable(store):
    store.create_gallery("g", DIM)
    store.add_many("g", [(f"s{i}", _basis(i), {}) for i in range(DIM)])
    store.delete("g", "s0")
    hits = store.search("g", _basis(DIM - 1), k=DIM)
    assert "s0" not in {h.id for h in hits} and hits[0].id == f"s{DIM - 1}"
    assert store.get("g", f"s{DIM - 1}").id == f"s{DIM - 1}"


def test_filter_after_deletes_and_upserts(store):
    """Filters stay exact as rows move (delete) and metadata changes (upsert)."""
    store.create_gallery("g", DIM)
    rng = np.random.default_rng(5)
    meta = {f"s{i}": {"c": int(i % 4), "tag": ["x", "y"][i % 2]} for i in range(60)}
    store.add_many("g", [(sid, rng.normal(size=DIM).tolist(), m) for sid, m in meta.items()])
    for i in range(0, 60, 7):
        store.delete("g", f"s{i}")
        del meta[f"s{i}"]
    for i in range(1, 60, 9):
        if f"s{i}" in meta:
            meta[f"s{i}"] = {"c": 9, "tag": [1, 2]}  # a list value never matches a scalar
            store.add("g", f"s{i}", rng.normal(size=DIM).tolist(), meta[f"s{i}"])
    for flt in ({"c": 1}, {"c": [0, 9]}, {"tag": "y", "c": [1, 3]}, {"tag": "x"}, {"c": True}):
        hits = store.search("g", rng.normal(size=DIM).tolist(), k=100, filter=flt)
        want = {sid for sid, m in meta.items() if matches(m, check_filter(flt))}
        assert {h.id for h in hits} == want, flt


def test_reopen_persists(store):
    store.create_gallery("g", DIM, "m")
    store.add_many("g", [(f"s{i}", _basis(i), {"i": i}) for i in range(5)])
    store.delete("g", "s2")
    store.close()
    again = _open(store.kind, store.tmp)
    try:
        assert again.get_gallery("g").count == 4
        assert again.get_gallery("g").model == "m"
        assert again.get("g", "s4").metadata == {"i": 4}
        assert again.search("g", _basis(3), k=1)[0].id == "s3"
    finally:
        again.close()
    store.close = lambda: None


def test_filter_helpers():
    f = check_filter({"a": 1, "b": ["x", "y"]})
    assert f == {"a": [1], "b": ["x", "y"]}
    assert matches({"a": 1, "b": "y"}, f)
    assert not matches({"a": True, "b": "y"}, f)  # bool is not int
    assert not matches({"b": "y"}, f)
    assert check_filter({}) is None


def test_sqlite_sees_other_process_writes(tmp_path):
    a = SQLiteGalleryStore(tmp_path / "g.sqlite3")
    b = SQLiteGalleryStore(tmp_path / "g.sqlite3")
    try:
        a.create_gallery("g", DIM)
        a.add("g", "x", _basis(2), {"k": 1})
        assert b.get_gallery("g").count == 1
        assert b.search("g", _basis(2), k=1)[0].id == "x"
        b.delete("g", "x")
        b.add("g", "y", _basis(3))
        assert [h.id for h in a.search("g", _basis(3), k=5)] == ["y"]
    finally:
        a.close()
        b.close()


def test_model_version_kept_and_checked(store):
    from service.errors import GalleryModelMismatchError
    from service.gallery.base import check_model

    info = store.create_gallery("g", DIM, "emb", "a" * 64)
    assert info.model_version == "a" * 64
    store.close()
    again = _open(store.kind, store.tmp)
    try:
        info = again.get_gallery("g")
        assert (info.model, info.model_version) == ("emb", "a" * 64)
        check_model(info, "emb", "a" * 64)  # same model, same version: fine
        with pytest.raises(GalleryModelMismatchError, match="version aaaaaaaaaaaa"):
            check_model(info, "emb", "b" * 64)
        with pytest.raises(GalleryModelMismatchError, match="not 'other'"):
            check_model(info, "other", "a" * 64)
        from service.errors import http_status

        assert http_status(GalleryModelMismatchError) == 409
        legacy = again.create_gallery("old", DIM, "emb")  # no version recorded: not checked
        check_model(legacy, "emb", "b" * 64)
    finally:
        again.close()
    store.close = lambda: None


def test_sqlite_store_from_before_model_versions_migrates(tmp_path):
    import sqlite3

    path = tmp_path / "g.sqlite3"
    db = sqlite3.connect(str(path))
    db.executescript(
        "CREATE TABLE galleries (name TEXT PRIMARY KEY, dim INTEGER NOT NULL, model TEXT NOT NULL,"
        " created_at REAL NOT NULL);"
        "CREATE TABLE shapes (gallery TEXT NOT NULL REFERENCES galleries(name) ON DELETE CASCADE,"
        " id TEXT NOT NULL, vector BLOB NOT NULL, metadata TEXT NOT NULL,"
        " PRIMARY KEY (gallery, id));"
    )
    vec = np.asarray(_basis(1), dtype=np.float32).tobytes()
    db.execute("INSERT INTO galleries VALUES ('g', ?, 'emb', 1.0)", (DIM,))
    db.execute("INSERT INTO shapes VALUES ('g', 'x', ?, '{\"k\": 1}')", (vec,))
    db.commit()
    db.close()
    for _ in range(2):  # the second open finds the column already there
        s = SQLiteGalleryStore(path)
        try:
            info = s.get_gallery("g")
            assert (info.count, info.model, info.model_version) == (1, "emb", "")
            assert s.search("g", _basis(1), k=1)[0].id == "x"  # nothing stored was lost
            if not any(g.name == "new" for g in s.list_galleries()):
                s.create_gallery("new", DIM, "emb", "c" * 64)
            assert s.get_gallery("new").model_version == "c" * 64
        finally:
            s.close()
