"""ESICUP polygons rasterized into ore libraries (``orepack import-esicup``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from orepack.cli import main
from orepack.esicup import EsicupError, convert, rasterize
from orepack.evaluate import evaluate
from orepack.ores import SAMPLE_DIR, load_instances, load_library

# the ESICUP sources the committed libraries were converted from (shipped with the repository)
ESICUP_DIR = Path(__file__).resolve().parents[1] / "sample_libraries" / "esicup"
COMMITTED = ["jakobs2", "fu", "shapes0", "swim", "blaz1"]


def item(i, pts, demand=1):
    return {
        "id": i,
        "demand": demand,
        "allowed_orientations": [0.0],
        "shape": {"type": "simple_polygon", "data": pts + [pts[0]]},
    }


def test_square_rasterizes_at_the_unit():
    sq = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
    m, exact = rasterize(sq, 1.0)
    assert m.shape == (4, 4) and m.all() and exact == pytest.approx(16)
    m2, _ = rasterize(sq, 2.0)
    assert m2.shape == (2, 2) and m2.all()


def test_orientation_is_the_plot_of_the_polygon_not_a_mirror():
    # right triangle with the right angle at the origin: bottom-left in a plot (y up)
    tri = np.array([[0, 0], [4, 0], [0, 4]], float)
    m, _ = rasterize(tri, 1.0, coverage=0.4)  # the diagonal cells are half covered: keep them
    assert m.shape == (4, 4)
    assert m[-1].all()  # bottom row (y in [0, 1]) is full
    assert m[0, 0] == 1 and m[0, 1:].sum() == 0  # top row: only the left cell
    assert m[:, 0].all()  # left column full


def test_tiny_item_keeps_one_cell_and_records_the_error():
    data = {
        "name": "t",
        "items": [
            item(0, [[0, 0], [0.2, 0], [0.2, 0.2], [0, 0.2]]),
            item(1, [[0, 0], [3, 0], [3, 2], [0, 2]]),
        ],
    }
    lib = convert(data, 1.0, "t")
    assert lib["ores"][0]["rows"] == ["1"]
    assert lib["ores"][0]["area_error"] > 10  # 1 cell for 0.04 of a cell
    assert lib["ores"][1]["rows"] == ["111", "111"]
    assert lib["ores"][0]["id"] == "t-0" and lib["ores"][0]["demand"] == 1


@pytest.mark.parametrize(
    "data,match",
    [
        ({"name": "x"}, "items"),
        ({"items": []}, "items"),
        ({"items": [{"id": 0}]}, "shape"),
        ({"items": [{"id": 0, "shape": {"type": "multi_polygon", "data": []}}]}, "not supported"),
        ({"items": [{"id": 0, "shape": {"data": [[0, 0], [1, 1]]}}]}, "3 distinct points"),
        ({"items": [{"id": 0, "shape": {"data": [[0, 0], [1, 1], [2, 2]]}}]}, "zero area"),
        ({"items": [{"id": 0, "shape": {"data": [[0, 0], ["a", 1], [2, 2]]}}]}, "numbers"),
        (
            {"items": [item(0, [[0, 0], [1, 0], [1, 1]]), item(0, [[0, 0], [1, 0], [1, 1]])]},
            "duplicate",
        ),
    ],
)
def test_malformed_data_is_refused_with_a_message(data, match):
    with pytest.raises(EsicupError, match=match):
        convert(data, 1.0, "x")


def test_bad_units_are_refused():
    data = {"items": [item(0, [[0, 0], [100, 0], [100, 100], [0, 100]])]}
    with pytest.raises(EsicupError, match="positive"):
        convert(data, 0, "x")
    with pytest.raises(EsicupError, match="larger unit"):
        convert(data, 1.0, "x")  # 100 cells a side
    with pytest.raises(EsicupError, match="coverage"):
        convert(data, 10.0, "x", coverage=0)


def test_cli_writes_a_loadable_library_and_preview(tmp_path, capsys):
    src = tmp_path / "toy.json"
    src.write_text(
        json.dumps(
            {
                "name": "toy",
                "strip_height": 10,
                "items": [
                    item(0, [[0, 0], [6, 0], [6, 2], [2, 2], [2, 6], [0, 6]]),  # an L
                    item(1, [[0, 0], [4, 0], [4, 4], [0, 4]], demand=3),
                ],
            }
        )
    )
    out = tmp_path / "toy_lib.json"
    assert main(["import-esicup", str(src), "--unit", "2", "--out", str(out)]) == 0
    assert "toy_lib: 2 ores" in capsys.readouterr().out
    lib = load_library(out)
    assert lib.name == "toy_lib" and len(lib.ores) == 2
    assert lib["toy-0"].rows == ["100", "100", "111"]
    assert out.with_suffix(".png").stat().st_size > 0


@pytest.mark.parametrize(
    "args,match",
    [
        (["missing.json"], "no such file"),
        (["BAD"], "not valid JSON"),
        (["GOOD", "--unit", "-1"], "positive"),
        (["GOOD", "--out-name", "x.txt"], "must be a .json"),
        (["GOOD", "--out-name", "nodir/x.json"], "does not exist"),
    ],
)
def test_cli_bad_input_is_one_line_and_status_2(tmp_path, capsys, args, match):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"items": [item(0, [[0, 0], [2, 0], [2, 2], [0, 2]])]}))
    argv = ["import-esicup"]
    unit, out = "1", str(tmp_path / "o.json")
    rest = list(args)
    if "--unit" in rest:
        unit = rest[rest.index("--unit") + 1]
    if "--out-name" in rest:
        out = str(tmp_path / rest[rest.index("--out-name") + 1])
    f = {"BAD": str(bad), "GOOD": str(good)}.get(rest[0], str(tmp_path / rest[0]))
    argv += [f, "--unit", unit, "--out", out]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("orepack import-esicup: error:") and match in err
    assert "\n" not in err and "Traceback" not in err


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_libraries_load_and_their_instances_hold_20_to_60_ores(name):
    lib = load_library(f"esicup_{name}")
    inst = load_instances()[f"ESICUP-{name}"]
    assert inst.library == lib.name and set(inst.ores) == set(lib.ids)
    assert (SAMPLE_DIR / f"esicup_{name}.png").exists()
    res = evaluate("bottom-left", lib.name, inst.id, episodes=2, seed=0)
    assert 20 <= res["placed_mean"] <= 60


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_libraries_are_the_converter_output(name):
    committed = json.loads((SAMPLE_DIR / f"esicup_{name}.json").read_text())
    data = json.loads((ESICUP_DIR / f"{name}.json").read_text())
    again = convert(
        data, committed["source"]["unit"], committed["name"], source_file=f"{name}.json"
    )
    assert [o["rows"] for o in again["ores"]] == [o["rows"] for o in committed["ores"]]
    assert again["bins"] == committed["bins"]
