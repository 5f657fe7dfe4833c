"""Write the sample libraries (JSON + PNG previews) of orepack.

The paper's library figures are not available, so these libraries were designed here:

* ``library1``: large unit standard length (40 mm); 20 irregular ores of 2-5 cells a side
  (tetromino-like, notched and rounded outlines) plus 4 rectangles marked ``train_only``;
  default bin 20 x 20.
* ``library2``: small unit standard length (10 mm); 7 strongly irregular ores (L, U, S, T,
  notched and comb outlines) of 8-20 cells a side; bins 40 x 60, 60 x 60 (default), 80 x 60.
* ``generalization``: 6 new ores at library-1 scale, never used in training.

Run ``python sample_libraries/make_samples.py`` to regenerate the files (deterministic).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from orepack.preview import preview

HERE = Path(__file__).resolve().parent

LIB1 = {
    "L1-01": ["110", "011"],
    "L1-02": ["111", "010"],
    "L1-03": ["100", "111"],
    "L1-04": ["010", "111", "010"],
    "L1-05": ["110", "111"],
    "L1-06": ["0110", "1111", "0111"],
    "L1-07": ["1100", "1111", "0110"],
    "L1-08": ["011", "111", "110"],
    "L1-09": ["101", "111"],
    "L1-10": ["0010", "1111", "1110"],
    "L1-11": ["01110", "11111", "01100"],
    "L1-12": ["0110", "1111", "1111", "0110"],
    "L1-13": ["00111", "11111", "11100"],
    "L1-14": ["1110", "1111", "0111", "0010"],
    "L1-15": ["01100", "11110", "11111", "01110"],
    "L1-16": ["0111", "1110", "1100"],
    "L1-17": ["11100", "11111", "00111"],
    "L1-18": ["0100", "1110", "1111", "1110", "0100"],
    "L1-19": ["01110", "11111", "11111", "01110", "00100"],
    "L1-20": ["110", "111", "111", "011"],
}
LIB1_RECT = {
    "R-2x2": ["11", "11"],
    "R-2x3": ["111", "111"],
    "R-2x4": ["1111", "1111"],
    "R-3x3": ["111", "111", "111"],
}
GEN = {
    "G-01": ["0110", "1110", "0111", "0110"],
    "G-02": ["111", "110", "100"],
    "G-03": ["01010", "11111", "01110"],
    "G-04": ["1001", "1111", "0110"],
    "G-05": ["0011", "0111", "1110", "1000"],
    "G-06": ["11110", "01111"],
}


def _lib2() -> dict[str, np.ndarray]:
    """Seven strongly irregular outlines of 8-20 cells a side, drawn as unions of boxes."""

    def canvas(h, w):
        return np.zeros((h, w), np.uint8)

    ores = {}
    m = canvas(16, 10)  # L with a notch
    m[:, :4] = 1
    m[11:, :] = 1
    m[5:7, 2:4] = 0
    ores["L2-L"] = m
    m = canvas(12, 16)  # U
    m[:, :4] = 1
    m[:, 12:] = 1
    m[8:, :] = 1
    ores["L2-U"] = m
    m = canvas(14, 18)  # S / Z
    m[:6, :11] = 1
    m[8:, 7:] = 1
    m[4:10, 7:11] = 1
    ores["L2-S"] = m
    m = canvas(12, 15)  # T with a rounded stem
    m[:4, :] = 1
    m[4:, 5:10] = 1
    m[11, 5] = m[11, 9] = 0
    ores["L2-T"] = m
    m = canvas(20, 12)  # comb: spine with three teeth
    m[:, :4] = 1
    for r in (0, 8, 16):
        m[r : r + 4, 4:] = 1
    ores["L2-E"] = m
    m = canvas(10, 14)  # notched block with a bevel
    m[:, :] = 1
    m[:4, 5:9] = 0
    for i in range(3):
        m[9 - i, : 3 - i] = 0
    ores["L2-N"] = m
    m = canvas(18, 18)  # stair / zig-zag
    for i in range(3):
        m[6 * i : 6 * i + 6, 6 * i : min(18, 6 * i + 12)] = 1
    ores["L2-Z"] = m
    return ores


def rows(m) -> list[str]:
    if isinstance(m, list):
        return m
    return ["".join(str(int(v)) for v in r) for r in m]


def main() -> None:
    lib1 = {
        "name": "library1",
        "unit_length_mm": 40,
        "bins": {"default": [20, 20]},
        "ores": [
            {"id": k, "kind": "irregular", "train_only": False, "rows": v} for k, v in LIB1.items()
        ]
        + [
            {"id": k, "kind": "rectangle", "train_only": True, "rows": v}
            for k, v in LIB1_RECT.items()
        ],
    }
    lib2 = {
        "name": "library2",
        "unit_length_mm": 10,
        "bins": {"default": [60, 60], "small": [40, 60], "large": [80, 60]},
        "ores": [
            {"id": k, "kind": "irregular", "train_only": False, "rows": rows(v)}
            for k, v in _lib2().items()
        ],
    }
    gen = {
        "name": "generalization",
        "unit_length_mm": 40,
        "bins": {"default": [20, 20]},
        "ores": [
            {"id": k, "kind": "irregular", "train_only": False, "rows": v} for k, v in GEN.items()
        ],
    }
    ids1 = list(LIB1)
    instances = {
        "instances": [
            {"id": "S-5-1", "library": "library1", "ores": ids1[0:5], "bin": [20, 20]},
            {"id": "S-5-2", "library": "library1", "ores": ids1[5:10], "bin": [20, 20]},
            {"id": "S-5-3", "library": "library1", "ores": ids1[10:15], "bin": [20, 20]},
            {"id": "S-5-4", "library": "library1", "ores": ids1[15:20], "bin": [20, 20]},
            {"id": "S-10-1", "library": "library1", "ores": ids1[0:10], "bin": [20, 20]},
            {"id": "S-10-2", "library": "library1", "ores": ids1[10:20], "bin": [20, 20]},
            {"id": "S-15-1", "library": "library1", "ores": ids1[0:15], "bin": [20, 20]},
            {"id": "S-20-1", "library": "library1", "ores": ids1, "bin": [20, 20]},
            {"id": "E1", "library": "library2", "ores": list(_lib2()), "bin": [40, 60]},
            {"id": "E2", "library": "library2", "ores": list(_lib2()), "bin": [60, 60]},
            {"id": "E3", "library": "library2", "ores": list(_lib2()), "bin": [80, 60]},
            {"id": "E-1", "library": "generalization", "ores": list(GEN)[:3], "bin": [20, 20]},
            {"id": "E-2", "library": "generalization", "ores": list(GEN), "bin": [20, 20]},
        ]
    }
    for lib in (lib1, lib2, gen):
        (HERE / f"{lib['name']}.json").write_text(json.dumps(lib, indent=1) + "\n")
        preview(lib, HERE / f"{lib['name']}.png")
    extra = HERE / "instances_extra.json"
    if extra.exists():  # instances of converted libraries (ESICUP), kept by import-esicup
        instances["instances"] += json.loads(extra.read_text())["instances"]
    (HERE / "instances.json").write_text(json.dumps(instances, indent=1) + "\n")


if __name__ == "__main__":
    main()
