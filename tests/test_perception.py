"""Perception: synthetic photos with known truth -> matrices; every bad input -> one error.

Quality is asserted on small fixed-seed sets (20 ore photos, 20 bin photos); the full
numbers and the timings are in benchmarks/bench_perception.py.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from orepack.cli import main
from orepack.errors import OrepackError
from orepack.ores import random_ore
from orepack.perception import (
    CONSERVATIVE_THRESHOLD,
    Perception,
    PerceptionError,
    load_image,
    perceive_bin,
    perceive_ore,
    random_bin_matrix,
    resolution_study,
    synth_bin_photo,
    synth_ore_photo,
)
from orepack.perception.synth import ore_outline, rasterize_outline

UNIT, MARKER = 40.0, 50.0
#: Photos in the tests are 960 x 540 (the benchmark uses 1280 x 720): faster, and harder.
SIZE = (960, 540)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two matrices aligned at their upper-left corners (both are tight boxes)."""
    h, w = max(a.shape[0], b.shape[0]), max(a.shape[1], b.shape[1])
    A = np.zeros((h, w), bool)
    B = np.zeros((h, w), bool)
    A[: a.shape[0], : a.shape[1]] = a > 0
    B[: b.shape[0], : b.shape[1]] = b > 0
    return float((A & B).sum() / max(1, (A | B).sum()))


def ore_case(seed: int, **kw):
    rng = np.random.default_rng(seed)
    m = random_ore(rng, (6, 6)).matrix
    img, truth = synth_ore_photo(m, UNIT, MARKER, rng, size=SIZE, **kw)
    return m, img, truth


@pytest.fixture(scope="module")
def ore_photos():
    return [ore_case(s) for s in range(20)]


@pytest.fixture(scope="module")
def one_ore():
    return ore_case(7, outline="cells")


# ----------------------------------------------------------------------------- quality
def test_ore_quality_on_20_photos(ore_photos):
    ious, exact = [], 0
    for _, img, truth in ore_photos:
        p = perceive_ore(img, UNIT, MARKER)
        ious.append(iou(p.matrix, truth))
        exact += p.matrix.shape == truth.shape and bool((p.matrix == truth).all())
    assert np.mean(ious) >= 0.95
    assert exact >= 17  # the benchmark's share over 100 photos is near 1


def test_ore_matrix_is_a_tight_box_in_the_marker_frame(one_ore):
    m, img, truth = one_ore
    p = perceive_ore(img, UNIT, MARKER)
    assert p.matrix.dtype == np.uint8 and set(np.unique(p.matrix)) <= {0, 1}
    for edge in (p.matrix[0], p.matrix[-1], p.matrix[:, 0], p.matrix[:, -1]):
        assert edge.any()
    np.testing.assert_array_equal(p.matrix, truth)
    # the scale comes from the marker: unit_px = unit_mm * px_per_mm
    assert p.info["unit_px"] == pytest.approx(UNIT * p.info["px_per_mm"])
    assert p.coverage.shape == p.matrix.shape
    assert ((p.coverage > 0.5) == (p.matrix > 0)).all()


def test_ore_rotated_photo_keeps_marker_axes():
    """A camera rolled by 90 degrees: the matrix is read in the marker's frame, not the
    image's, so it does not change."""
    m, img, truth = ore_case(11, outline="cells", roll_deg=3.0)
    a = perceive_ore(img, UNIT, MARKER).matrix
    b = perceive_ore(np.ascontiguousarray(np.rot90(img)), UNIT, MARKER).matrix
    np.testing.assert_array_equal(a, truth)
    np.testing.assert_array_equal(b, truth)


@pytest.mark.parametrize("seed", range(6))
def test_conservative_threshold_keeps_the_ore_inside_its_cells(seed):
    """Smooth rocks turned against the marker cut cells partly. With the conservative
    setting no more than a sliver of the ore lies outside the matrix's cells; the default
    rule leaves some out (and adds others), keeping the area close."""
    rng = np.random.default_rng(100 + seed)
    m = random_ore(rng, (5, 5)).matrix
    rot = float(rng.uniform(-15, 15))
    img, _ = synth_ore_photo(
        m,
        UNIT,
        MARKER,
        rng,
        outline="smooth",
        ore_rotation_deg=rot,
        threshold=CONSERVATIVE_THRESHOLD,
    )
    p0 = perceive_ore(img, UNIT, MARKER, threshold=CONSERVATIVE_THRESHOLD)
    p5 = perceive_ore(img, UNIT, MARKER)
    # coverage of every cell of the conservative grid is known; what it leaves out is the
    # coverage of the cells it does not mark, and that is nothing
    assert (p0.coverage[p0.matrix == 0] <= 1.0 / p0.info["unit_px"] + 1e-9).all()
    assert p0.matrix.sum() >= p5.matrix.sum()
    # the ore's area outside the marked cells: tiny for the conservative rule
    cell_mm2 = UNIT * UNIT
    outside0 = float(p0.coverage[p0.matrix == 0].sum() * cell_mm2)
    assert outside0 <= 0.01 * p0.info["ore_area_mm2"]
    # the default rule is closer in area
    err5 = abs(p5.matrix.sum() * cell_mm2 / p5.info["ore_area_mm2"] - 1)
    err0 = abs(p0.matrix.sum() * cell_mm2 / p0.info["ore_area_mm2"] - 1)
    assert err5 <= err0


def test_conservative_against_the_exact_outline():
    """The same check against the truth the photo was drawn from (not the perceived mask)."""
    rng = np.random.default_rng(5)
    m = random_ore(rng, (5, 5)).matrix
    img, truth0 = synth_ore_photo(
        m,
        UNIT,
        MARKER,
        rng,
        outline="smooth",
        roughness=0.0,
        ore_rotation_deg=9.0,
        threshold=CONSERVATIVE_THRESHOLD,
    )
    p0 = perceive_ore(img, UNIT, MARKER, threshold=CONSERVATIVE_THRESHOLD)
    # the exact rasterization with t=0 marks every touched cell; the perceived one may only
    # drop cells touched by less than about a pixel, so it holds nearly all of the truth
    h, w = max(truth0.shape[0], p0.matrix.shape[0]), max(truth0.shape[1], p0.matrix.shape[1])
    T = np.zeros((h, w), bool)
    P = np.zeros((h, w), bool)
    T[: truth0.shape[0], : truth0.shape[1]] = truth0 > 0
    P[: p0.matrix.shape[0], : p0.matrix.shape[1]] = p0.matrix > 0
    assert (T & ~P).sum() <= 1
    # and it is not wildly larger (the camera's slight tilt makes the marker's scale a
    # percent or two off at the ore, which can add a touched row or column)
    assert P.sum() <= 1.5 * T.sum()


def test_bin_quality_on_20_photos():
    correct = total = 0
    for s in range(20):
        rng = np.random.default_rng(1000 + s)
        L, W = int(rng.integers(5, 21)), int(rng.integers(5, 21))
        M, labels = random_bin_matrix(rng, (L, W))
        img, truth = synth_bin_photo(M, rng, labels=labels, size=SIZE)
        p = perceive_bin(img, (L, W))
        assert p.matrix.shape == (L, W)
        correct += int((p.matrix == truth).sum())
        total += truth.size
    assert correct / total >= 0.99


@pytest.mark.parametrize("polarity", ["light-floor", "dark-floor"])
def test_bin_both_polarities_empty_and_busy(polarity):
    rng = np.random.default_rng(7)
    empty = (np.zeros((8, 10), np.uint8), None)
    for M, labels in (empty, random_bin_matrix(rng, (8, 10), fill=0.6)):
        img, truth = synth_bin_photo(M, rng, labels=labels, polarity=polarity)
        np.testing.assert_array_equal(perceive_bin(img, (8, 10)).matrix, truth)


def test_bin_floor_colour_for_a_nearly_full_bin():
    """With one big ore covering most of the floor the most common colour is the ore's;
    a known floor colour (the simulator calibrates it on the empty bin) settles it."""
    M = np.ones((8, 8), np.uint8)
    M[0, :3] = 0
    floor = (210, 215, 220)
    img, truth = synth_bin_photo(M, 3, floor=floor, polarity="light-floor")
    np.testing.assert_array_equal(perceive_bin(img, (8, 8), floor_color=floor).matrix, truth)


def test_bin_corners_and_orientation():
    """Rows run down the image: a photo turned upside down gives the matrix turned by 180."""
    M, labels = random_bin_matrix(3, (6, 9), fill=0.5)
    img, truth = synth_bin_photo(M, 3, labels=labels, roll_deg=2.0)
    p = perceive_bin(img, "6x9")
    np.testing.assert_array_equal(p.matrix, truth)
    tl, tr, br, bl = np.array(p.info["corners"])
    assert tl[0] < tr[0] and bl[0] < br[0] and tl[1] < bl[1] and tr[1] < br[1]
    q = perceive_bin(np.ascontiguousarray(img[::-1, ::-1]), (6, 9))
    np.testing.assert_array_equal(q.matrix, truth[::-1, ::-1])


def test_bin_photo_of_the_other_aspect_is_refused():
    M = np.zeros((6, 12), np.uint8)
    img, _ = synth_bin_photo(M, 4)
    with pytest.raises(PerceptionError, match="looks 6x12"):
        perceive_bin(img, (12, 6))


# ----------------------------------------------------------------------------- contract
def test_to_json_contract_and_text(one_ore):
    _, img, truth = one_ore
    p = perceive_ore(img, UNIT, MARKER)
    j = p.to_json()
    assert set(j) == {"rows", "shape", "area_cells", "ms"}
    assert j["shape"] == list(truth.shape) and j["area_cells"] == int(truth.sum())
    assert j["rows"] == ["".join(str(int(v)) for v in r) for r in truth]
    assert isinstance(j["ms"], float) and j["ms"] > 0
    json.dumps(j)
    assert p.text().splitlines()[0] == "".join("#" if v else "." for v in truth[0])
    dbg = p.debug
    assert dbg.shape == img.shape and dbg.dtype == np.uint8
    assert p.debug is dbg  # drawn once


def test_inputs_path_bytes_gray_bgra_float(tmp_path, one_ore):
    _, img, truth = one_ore
    f = tmp_path / "ore.png"
    cv2.imwrite(str(f), img)
    data = f.read_bytes()
    outs = [
        perceive_ore(str(f), UNIT, MARKER),
        perceive_ore(f, UNIT, MARKER),
        perceive_ore(data, UNIT, MARKER),
        perceive_ore(cv2.cvtColor(img, cv2.COLOR_BGR2BGRA), UNIT, MARKER),
        perceive_ore(img.astype(np.float32) / 255.0, UNIT, MARKER),
    ]
    for p in outs:
        np.testing.assert_array_equal(p.matrix, truth)
    g = load_image(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert g.shape == img.shape


def test_same_seed_same_photo():
    a = synth_ore_photo(random_ore(1, (4, 4)).matrix, UNIT, MARKER, 9)
    b = synth_ore_photo(random_ore(1, (4, 4)).matrix, UNIT, MARKER, 9)
    np.testing.assert_array_equal(a[0], b[0])
    c = synth_bin_photo(np.eye(5, dtype=np.uint8), 9)
    d = synth_bin_photo(np.eye(5, dtype=np.uint8), 9)
    np.testing.assert_array_equal(c[0], d[0])


def test_rasterize_outline_rules():
    m = np.array([[1, 1, 0], [0, 1, 1]], np.uint8)
    exact, cov = rasterize_outline(ore_outline(m, "cells"))
    np.testing.assert_array_equal(exact, m)
    assert set(np.round(cov.ravel(), 6)) <= {0.0, 1.0}
    # a 1.2 x 1.2 square from the origin: 0.5 keeps 1 cell, conservative keeps 4
    sq = np.array([[0, 0], [1.2, 0], [1.2, 1.2], [0, 1.2]])
    assert rasterize_outline(sq, 0.5)[0].sum() == 1
    assert rasterize_outline(sq, 0.0)[0].sum() == 4


def test_resolution_study_area_error_shrinks_with_the_unit():
    st = resolution_study(units_mm=(10.0, 40.0, 80.0))
    rows = st["rows"]
    sizes = [r["shape"][0] * r["shape"][1] for r in rows]
    assert sizes[0] > sizes[1] > sizes[2]
    assert abs(rows[0]["area_error"]) < 0.05
    # the conservative rule always over-estimates, and more at coarse units
    assert all(r["area_error_conservative"] > 0 for r in rows)
    assert rows[0]["area_error_conservative"] < rows[-1]["area_error_conservative"]
    # the photo gives the exact outline's matrix up to a pixel's worth at a fine unit
    assert abs(rows[0]["area_error"] - rows[0]["exact_area_error"]) < 0.02


# ----------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def floor_only():
    img, _ = synth_ore_photo(
        np.ones((1, 1), np.uint8),
        UNIT,
        MARKER,
        3,
        outline_mm=np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]]),
    )
    return img


def test_not_an_image_and_empty_file(tmp_path):
    with pytest.raises(PerceptionError, match="not an image"):
        perceive_ore(b"hello, this is text", UNIT, MARKER)
    f = tmp_path / "empty.png"
    f.write_bytes(b"")
    with pytest.raises(PerceptionError, match="empty"):
        perceive_ore(f, UNIT, MARKER)
    with pytest.raises(PerceptionError, match="empty"):
        perceive_bin(b"", (5, 5))
    with pytest.raises(PerceptionError, match="not found"):
        perceive_ore(tmp_path / "nope.png", UNIT, MARKER)
    with pytest.raises(PerceptionError, match="not a file"):
        perceive_ore(tmp_path, UNIT, MARKER)
    with pytest.raises(PerceptionError, match="shape"):
        perceive_ore(np.zeros((40, 40, 2), np.uint8), UNIT, MARKER)
    with pytest.raises(PerceptionError, match="too small"):
        perceive_ore(np.zeros((10, 10, 3), np.uint8), UNIT, MARKER)
    with pytest.raises(PerceptionError, match="cannot read"):
        perceive_ore(12345, UNIT, MARKER)


def test_broken_uploads_only_raise_perception_errors(one_ore):
    """The lab maps PerceptionError to 422: truncated or corrupted files must not raise
    anything else."""
    _, img, _ = one_ore
    ok, png = cv2.imencode(".png", img)
    ok2, jpg = cv2.imencode(".jpg", img)
    assert ok and ok2
    rng = np.random.default_rng(0)
    blobs = [png.tobytes()[:n] for n in (8, 33, 100, 5000)]
    blobs += [jpg.tobytes()[:n] for n in (2, 200, 3000)]
    flipped = bytearray(jpg.tobytes())
    for i in rng.integers(200, len(flipped), 60):
        flipped[i] ^= 0xFF
    blobs += [bytes(flipped), rng.bytes(4000), b"\x89PNG\r\n\x1a\n" + rng.bytes(500)]
    for b in blobs:
        for fn in (lambda x: perceive_ore(x, UNIT, MARKER), lambda x: perceive_bin(x, (5, 5))):
            try:
                fn(b)
            except PerceptionError:
                pass


def test_no_marker():
    m = random_ore(2, (4, 4)).matrix
    img, _ = synth_ore_photo(m, UNIT, MARKER, 2, with_marker=False)
    with pytest.raises(PerceptionError, match="no marker"):
        perceive_ore(img, UNIT, MARKER)


def test_no_ore(floor_only):
    with pytest.raises(PerceptionError, match="no ore"):
        perceive_ore(floor_only, UNIT, MARKER)


def test_more_than_one_ore():
    m = random_ore(4, (4, 4)).matrix
    img, _ = synth_ore_photo(m, UNIT, MARKER, 4, extra_ores=1)
    with pytest.raises(PerceptionError, match="more than one ore"):
        perceive_ore(img, UNIT, MARKER)


def test_ore_touching_the_border(one_ore):
    _, img, _ = one_ore
    p = perceive_ore(img, UNIT, MARKER)
    A = np.array(p.info["affine_mm_to_px"])
    centre_mm = np.array(p.info["grid_origin_mm"]) + np.array(p.info["ore_extent_mm"]) / 2
    ox, oy = A[:, :2] @ centre_mm + A[:, 2]
    mx, my = np.array(p.info["marker_corners"]).mean(axis=0)
    # cut the photo through the ore's centre, keeping the marker's side
    if abs(ox - mx) > abs(oy - my):
        cut = img[:, : int(ox)] if mx < ox else img[:, int(ox) :]
    else:
        cut = img[: int(oy)] if my < oy else img[int(oy) :]
    with pytest.raises(PerceptionError, match="touches the image border"):
        perceive_ore(np.ascontiguousarray(cut), UNIT, MARKER)


@pytest.mark.parametrize("unit", [0.0, -5.0, math.nan, math.inf, 1e6, 0.5, 5000.0, "abc"])
def test_absurd_unit_length(one_ore, unit):
    _, img, _ = one_ore
    with pytest.raises(PerceptionError, match="unit length"):
        perceive_ore(img, unit, MARKER)


@pytest.mark.parametrize("marker", [0.0, -1.0, math.nan])
def test_absurd_marker_size(one_ore, marker):
    _, img, _ = one_ore
    with pytest.raises(PerceptionError, match="marker size"):
        perceive_ore(img, UNIT, marker)


@pytest.mark.parametrize("t", [-0.1, 1.0, 1.5, "x"])
def test_threshold_out_of_range(one_ore, t):
    _, img, _ = one_ore
    with pytest.raises(PerceptionError, match="threshold"):
        perceive_ore(img, UNIT, MARKER, threshold=t)
    with pytest.raises(PerceptionError, match="threshold"):
        perceive_bin(img, (5, 5), threshold=t)


def test_bin_corners_not_found(floor_only):
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 255, (360, 640, 3), dtype=np.uint8)
    for img in (np.full((360, 640, 3), 128, np.uint8), noise):
        with pytest.raises(PerceptionError, match="bin corners not found"):
            perceive_bin(img, (10, 10))
    # an ore photo's marker (a black square in white paper) is not taken for a bin
    with pytest.raises(PerceptionError, match="no bin floor in the photo.*reference marker"):
        perceive_bin(floor_only, (10, 10))
    with pytest.raises(OrepackError, match="LxW"):
        perceive_bin(floor_only, "10by10")


# ----------------------------------------------------------------------------- CLI
def test_cli_ore_json_and_debug(tmp_path, capsys, one_ore):
    _, img, truth = one_ore
    f = tmp_path / "ore.png"
    cv2.imwrite(str(f), img)
    dbg = tmp_path / "dbg.png"
    rc = main(
        [
            "perceive",
            str(f),
            "--kind",
            "ore",
            "--unit-mm",
            "40",
            "--marker-mm",
            "50",
            "--json",
            "--debug",
            str(dbg),
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["shape"] == list(truth.shape) and out["area_cells"] == int(truth.sum())
    assert cv2.imread(str(dbg)).shape == img.shape
    rc = main(["perceive", str(f), "--kind", "ore", "--unit-mm", "40", "--marker-mm", "50"])
    cap = capsys.readouterr()
    # stdout: the matrix alone (``> file``); the summary line on stderr
    assert rc == 0 and set(cap.out) <= set("#.\n") and len(cap.out.splitlines()) == truth.shape[0]
    assert "cells" in cap.err


def test_cli_bin_json(tmp_path, capsys):
    M, labels = random_bin_matrix(5, (6, 7), fill=0.4)
    img, truth = synth_bin_photo(M, 5, labels=labels)
    f = tmp_path / "bin.jpg"
    cv2.imwrite(str(f), img)
    assert main(["perceive", str(f), "--kind", "bin", "--bin", "6x7", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rows"] == ["".join(str(int(v)) for v in r) for r in truth]


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--kind", "ore", "--marker-mm", "50"], "--unit-mm"),
        (["--kind", "ore", "--unit-mm", "40"], "--marker-mm"),
        (["--kind", "ore"], "--unit-mm and --marker-mm"),
        (["--kind", "bin"], "--bin"),
        (["--kind", "bin", "--bin", "5x5", "--unit-mm", "40"], "--kind ore"),
        (
            [
                "--kind",
                "ore",
                "--unit-mm",
                "40",
                "--marker-mm",
                "50",
                "--debug",
                "/nonexistent/x.png",
            ],
            "does not exist",
        ),
    ],
)
def test_cli_missing_or_wrong_options(tmp_path, capsys, one_ore, argv, msg):
    _, img, _ = one_ore
    f = tmp_path / "ore.png"
    cv2.imwrite(str(f), img)
    assert main(["perceive", str(f), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0] and "Traceback" not in err[0]


def test_cli_bad_files(tmp_path, capsys):
    empty = tmp_path / "e.png"
    empty.write_bytes(b"")
    text = tmp_path / "t.png"
    text.write_text("not a picture")
    for f, msg in ((empty, "empty"), (text, "not an image"), (tmp_path / "x.png", "not found")):
        assert main(["perceive", str(f), "--kind", "bin", "--bin", "5x5"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0]


def test_perception_dataclass_without_debug():
    p = Perception(matrix=np.ones((2, 2), np.uint8), ms=1.0)
    with pytest.raises(PerceptionError):
        _ = p.debug
    assert p.to_json()["area_cells"] == 4


# ----------------------------------------------------------------------------- sim
@pytest.mark.sim
def test_pybullet_rendered_bin():
    """A plain PyBullet scene (TinyRenderer, perspective camera above the centre): a light
    floor inside dark walls with cell-sized boxes, and the reverse polarity."""
    pb = pytest.importorskip("pybullet")
    L, W, c = 7, 9, 0.04
    rng = np.random.default_rng(0)
    for floor_rgb, wall_rgb in (
        ((0.85, 0.85, 0.82), (0.25, 0.22, 0.2)),
        ((0.2, 0.22, 0.25), (0.8, 0.8, 0.75)),
    ):
        M = (rng.random((L, W)) < 0.35).astype(np.uint8)
        cid = pb.connect(pb.DIRECT)
        try:

            def box(half, pos, rgb, cid=cid):
                vs = pb.createVisualShape(
                    pb.GEOM_BOX, halfExtents=half, rgbaColor=[*rgb, 1], physicsClientId=cid
                )
                pb.createMultiBody(0, -1, vs, basePosition=pos, physicsClientId=cid)

            fx, fy, t, h = L * c, W * c, 0.03, 0.06
            box([1, 1, 0.005], [0, 0, -0.005], (0.45, 0.5, 0.45))
            box([fy / 2, fx / 2, 0.005], [0, 0, 0.005], floor_rgb)
            for sx in (-1, 1):
                box([fy / 2 + t, t / 2, h / 2], [0, sx * (fx / 2 + t / 2), h / 2], wall_rgb)
                box([t / 2, fx / 2, h / 2], [sx * (fy / 2 + t / 2), 0, h / 2], wall_rgb)
            ore_rgb = [(0.6, 0.35, 0.2), (0.3, 0.55, 0.45), (0.55, 0.2, 0.2)]
            for i, j in zip(*np.nonzero(M), strict=True):
                box(
                    [c / 2 * 0.96, c / 2 * 0.96, 0.015],
                    [-fy / 2 + (j + 0.5) * c, fx / 2 - (i + 0.5) * c, 0.025],
                    ore_rgb[(i + j) % 3],
                )
            view = pb.computeViewMatrix([0, 0, 1.1], [0, 0, 0], [0, 1, 0], physicsClientId=cid)
            proj = pb.computeProjectionMatrixFOV(30, 4 / 3, 0.1, 3, physicsClientId=cid)
            w, hh, rgba, _, _ = pb.getCameraImage(
                640, 480, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=cid
            )
        finally:
            pb.disconnect(cid)
        img = np.reshape(np.asarray(rgba, np.uint8), (hh, w, 4))[:, :, 2::-1].copy()
        np.testing.assert_array_equal(perceive_bin(img, (L, W)).matrix, M)


def test_shipped_photos_refused_when_they_do_not_match():
    """The README's example on the shipped 10x12 bin photo with --bin 20x20 returned a 20x20
    matrix; the ore photo read as a bin returned an invented one (issue 20)."""
    from pathlib import Path

    figs = Path(__file__).parents[1] / "docs" / "figures"
    bin_photo, ore_photo = (str(figs / n) for n in ("bin_photo.jpg", "ore_photo.jpg"))
    assert perceive_bin(bin_photo, (10, 12)).matrix.shape == (10, 12)
    with pytest.raises(PerceptionError, match="does not match a 20x20 bin.*ratio 0.8"):
        perceive_bin(bin_photo, (20, 20))
    for b in ((10, 12), (20, 20)):
        with pytest.raises(PerceptionError, match="no bin floor in the photo"):
            perceive_bin(ore_photo, b)
    from orepack.cli import main

    assert main(["perceive", bin_photo, "--kind", "bin", "--bin", "20x20"]) == 2
