import json

import numpy as np
import pytest

from orepack.ores import (
    Library,
    LibraryError,
    Ore,
    load_instances,
    load_library,
    parse_bin,
    random_library,
    random_ore,
    resolve_instance,
    unique_rotations,
)


def test_sample_libraries_match_the_issue():
    lib1 = load_library("library1")
    irregular = [o for o in lib1.ores if not o.train_only]
    assert len(irregular) == 20
    assert all(2 <= min(o.shape) and max(o.shape) <= 5 for o in irregular)
    assert any(o.train_only and o.kind == "rectangle" for o in lib1.ores)
    assert lib1.default_bin == (20, 20)
    lib2 = load_library("library2")
    assert len(lib2.ores) == 7
    assert all(8 <= min(o.shape) and max(o.shape) <= 20 for o in lib2.ores)
    assert set(lib2.bins.values()) == {(40, 60), (60, 60), (80, 60)}
    gen = load_library("generalization")
    assert len(gen.ores) == 6
    assert not set(o.matrix.tobytes() for o in gen.ores) & set(
        o.matrix.tobytes() for o in lib1.ores if o.shape in [g.shape for g in gen.ores]
    )
    insts = load_instances()
    for iid in [
        "S-5-1",
        "S-5-2",
        "S-5-3",
        "S-5-4",
        "S-10-1",
        "S-10-2",
        "S-15-1",
        "S-20-1",
        "E1",
        "E2",
        "E3",
        "E-1",
        "E-2",
    ]:
        assert iid in insts
    assert len(insts["S-5-3"].ores) == 5 and len(insts["S-20-1"].ores) == 20
    assert all(not lib1[o].train_only for o in insts["S-20-1"].ores)
    assert [insts[e].bin for e in ("E1", "E2", "E3")] == [(40, 60), (60, 60), (80, 60)]


def test_round_trip(tmp_path):
    lib = load_library("library1")
    p = tmp_path / "lib.json"
    lib.save(p)
    again = load_library(p)
    assert again.content_hash() == lib.content_hash()
    assert [o.rows for o in again.ores] == [o.rows for o in lib.ores]


def test_trims_empty_borders():
    o = Ore.from_rows("x", ["0000", "0110", "0100", "0000"])
    assert o.rows == ["11", "10"]


@pytest.mark.parametrize(
    "rows, message",
    [
        (["11", "1"], "ragged"),
        (["12", "11"], "other than 0/1"),
        (["00", "00"], "empty ore"),
        ([], "non-empty list"),
        ("11", "non-empty list"),
    ],
)
def test_bad_ores_are_refused(rows, message):
    with pytest.raises(LibraryError, match=message):
        Ore.from_rows("bad", rows)


def _lib_json(tmp_path, data):
    p = tmp_path / "l.json"
    p.write_text(json.dumps(data))
    return p


def test_bad_library_files(tmp_path):
    with pytest.raises(LibraryError, match="no such file"):
        load_library(tmp_path / "missing.json")
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(LibraryError, match="not valid JSON"):
        load_library(p)
    dup = {"name": "d", "ores": [{"id": "a", "rows": ["1"]}, {"id": "a", "rows": ["11"]}]}
    with pytest.raises(LibraryError, match="duplicate ore id 'a'"):
        load_library(_lib_json(tmp_path, dup))
    big = {"name": "b", "bins": {"default": [3, 3]}, "ores": [{"id": "a", "rows": ["1111"]}]}
    with pytest.raises(LibraryError, match="larger than the bin"):
        load_library(_lib_json(tmp_path, big))
    with pytest.raises(LibraryError, match="unknown library"):
        load_library("nonexistent_library")


def test_unknown_ore_in_instance(tmp_path):
    p = tmp_path / "inst.json"
    p.write_text(
        json.dumps(
            {"instances": [{"id": "x", "library": "library1", "ores": ["nope"], "bin": [20, 20]}]}
        )
    )
    with pytest.raises(LibraryError, match="unknown ore id 'nope'"):
        load_instances(p)


def test_resolve_instance_and_bins():
    lib, pool, size, iid = resolve_instance("library1", "S-5-1")
    assert size == (20, 20) and iid == "S-5-1" and len(pool) == 5
    lib, pool, size, iid = resolve_instance("library1", None, "30x25")
    assert size == (30, 25) and len(pool) == len(lib.ores)
    with pytest.raises(LibraryError, match="belongs to library"):
        resolve_instance("library2", "S-5-1")
    with pytest.raises(LibraryError, match="larger than the bin"):
        resolve_instance("library2", "E1", "10x10")
    for bad in ["20", "ax3", "0x5", "20x20x2"]:
        with pytest.raises(LibraryError):
            parse_bin(bad)


def test_unique_rotations():
    assert unique_rotations(np.ones((2, 2), np.uint8)).tolist() == [True, False, False, False]
    assert unique_rotations(np.ones((1, 3), np.uint8)).tolist() == [True, True, False, False]
    s = np.array([[1, 1, 0], [0, 1, 1]], np.uint8)  # S: 180 degrees is the same
    assert unique_rotations(s).tolist() == [True, True, False, False]
    l_ = np.array([[1, 0], [1, 0], [1, 1]], np.uint8)
    assert unique_rotations(l_).tolist() == [True, True, True, True]


def test_generator_is_seeded_and_valid():
    a = random_ore(7, (5, 5))
    b = random_ore(7, (5, 5))
    assert np.array_equal(a.matrix, b.matrix)
    rng = np.random.default_rng(0)
    for _ in range(50):
        o = random_ore(rng, (6, 5))
        h, w = o.shape
        assert h <= 6 and w <= 5 and o.area > 0
        assert (
            o.matrix[0].any()
            and o.matrix[-1].any()
            and o.matrix[:, 0].any()
            and o.matrix[:, -1].any()
        )
    lib = random_library(3, n=6)
    assert isinstance(lib, Library) and len(set(lib.ids)) == 6
    # non-convex option produces at least some non-convex ores
    nonconvex = [random_ore(i, (5, 5), convex=False) for i in range(20)]
    assert any(o.area < o.matrix.size for o in nonconvex)
