"""Manifests: freshness by key, size and sha256; stale temporaries; only listed files deleted."""

from __future__ import annotations

import hashlib
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mimika._atomic import atomic_path
from mimika.job.manifest import Manifest, TEMP_FILE, is_fresh, read_manifest, remove_stale_temporaries, sha256_file
from mimika.job.spec import canonical_hash


def test_sha256_file_matches_hashlib(tmp_path, rng):
    p = tmp_path / "blob.bin"
    data = rng.integers(0, 256, 3 * (1 << 20) + 17, dtype="u1").tobytes()  # several read chunks
    p.write_bytes(data)
    assert sha256_file(p) == hashlib.sha256(data).hexdigest()


def test_fresh_needs_key_size_and_hash(tmp_path):
    man = Manifest(tmp_path, "u", {"take": {"path": "t", "sha256": "0"}}, "plan")
    (tmp_path / "u").mkdir()
    (tmp_path / "u" / "a.txt").write_text("hello")
    entry = man.add("u/a.txt", "take", "k1")
    assert is_fresh(tmp_path, "u/a.txt", entry, "k1")
    assert not is_fresh(tmp_path, "u/a.txt", entry, "k2")  # settings changed
    (tmp_path / "u" / "a.txt").write_text("hellO")  # same size, other bytes
    assert not is_fresh(tmp_path, "u/a.txt", entry, "k1")
    (tmp_path / "u" / "a.txt").unlink()
    assert not is_fresh(tmp_path, "u/a.txt", entry, "k1")
    assert not is_fresh(tmp_path, "u/a.txt", None, "k1")


def test_manifest_round_trip_and_drop_only_listed(tmp_path):
    (tmp_path / "u").mkdir()
    for name in ("a", "b", "mine"):
        (tmp_path / "u" / name).write_text(name)
    man = Manifest(tmp_path, "u", {}, "plan")
    man.add("u/a", "frame", "k")
    man.add("u/b", "frame", "k")
    man.finish({"n": 1})
    data = read_manifest(tmp_path / "u" / "manifest.json")
    assert data["complete"] and data["summary"] == {"n": 1} and set(data["outputs"]) == {"u/a", "u/b"}
    again = Manifest(tmp_path, "u", {}, "plan")
    assert again.fresh("u/a", "k") and not again.fresh("u/b", "other")
    assert again.drop_unplanned({"u/a"}) == ["u/b"]
    assert sorted(p.name for p in (tmp_path / "u").iterdir()) == ["a", "manifest.json", "mine"]


@pytest.mark.parametrize("text", ["", "{not json", '{"format": "other", "outputs": {}}', '["a"]', "[" * 100_000 + "]" * 100_000])
def test_unusable_manifest_means_redo(tmp_path, text):
    p = tmp_path / "manifest.json"
    p.write_text(text)
    assert read_manifest(p) is None


def test_stale_temporaries_removed_and_nothing_else(tmp_path):
    d = tmp_path / "u" / "frames"
    d.mkdir(parents=True)
    with pytest.raises(RuntimeError):  # a writer that dies leaves nothing; SIGKILL would leave the temp
        with atomic_path(d / "f.0001.png") as tmp:
            tmp.write_bytes(b"x")
            kept_name = tmp.name
            raise RuntimeError
    assert TEMP_FILE.match(kept_name)
    stale = [d / ".f.0002.ab12cd.tmp.png", tmp_path / "u" / ".x.zz.tmp.usdc", tmp_path / ".report.q1.tmp.md"]
    for p in stale:
        p.write_bytes(b"half")
    scratch = tmp_path / "u" / ".x.abc.usdz.d"
    scratch.mkdir()
    (scratch / "x.usdc").write_bytes(b"a")
    keep = [d / "f.0001.png", d / ".hidden", tmp_path / "u" / "notes.tmp", tmp_path / "u" / "a.tmp.png"]
    for p in keep:
        p.write_bytes(b"keep")
    removed = remove_stale_temporaries(tmp_path)
    assert set(removed) == set(stale) | {scratch}
    assert all(p.exists() for p in keep) and not any(p.exists() for p in stale) and not scratch.exists()


@given(st.dictionaries(st.text(max_size=5), st.one_of(st.integers(), st.floats(allow_nan=False), st.text(max_size=5)),
                       max_size=6))
def test_canonical_hash_ignores_key_order(d):
    rev = dict(reversed(list(d.items())))
    assert canonical_hash(d) == canonical_hash(rev)
    assert canonical_hash(d) != canonical_hash({"x": d})


def test_each_save_is_json_dump_of_the_manifest_and_entries_are_not_edited_in_place(tmp_path):
    """Manifest.save keeps each entry's JSON between saves (a unit saves after every frame); the
    file must still be json.dump(indent=1) of the manifest, outputs sorted, after entries are
    added, replaced (by entries that compare equal but encode otherwise too: 1 and 1.0, keys in
    another order, -0.0) or dropped, names non-ASCII. An edit in place, which the kept text would
    miss, is refused; an entry put there by hand is frozen when saved."""
    unit = tmp_path / "u"
    unit.mkdir()
    m = Manifest(tmp_path, "u", {"take": {"path": "Jäw.c3d", "sha256": "x"}}, "plan")

    def written():
        doc = dict(m.data)
        doc["outputs"] = dict(sorted(m.data["outputs"].items()))
        assert (unit / "manifest.json").read_text(encoding="utf-8") == json.dumps(doc, indent=1, allow_nan=False) + "\n"

    for name in ("b.png", "a.png", "é.png"):
        (unit / name).write_bytes(name.encode())
        m.add(f"u/{name}", "frame", "k1")
        written()
    outputs = m.data["outputs"]
    for new in ({**outputs["u/a.png"], "size": 5}, {**outputs["u/a.png"], "size": 5.0}, {**outputs["u/a.png"], "size": -0.0},
                dict(reversed(list(outputs["u/a.png"].items()))), {"kind": "frame", "extra": {"n": [1, 2]}}):
        outputs["u/a.png"] = new  # replaced: a new entry, written again
        m.save()
        written()
    e = outputs["u/a.png"]
    with pytest.raises(TypeError, match="read-only"):
        e["kind"] = "texture"
    with pytest.raises(TypeError, match="read-only"):
        e["extra"]["n"].append(3)  # nested values too
    m.add("u/a.png", "frame", "k2")
    with pytest.raises(TypeError, match="read-only"):
        m.data["outputs"]["u/a.png"]["key"] = "k3"
    assert m.fresh("u/b.png", "k1") is False  # no old manifest: nothing kept
    del outputs["u/b.png"]  # dropped
    m.save()
    written()
