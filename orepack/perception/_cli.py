"""``orepack perceive``: one photo to a matrix, printed as the contract JSON or as text."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

from ._types import PerceptionError

__all__ = ["cli_perceive"]


def cli_perceive(args: argparse.Namespace) -> int:
    """Run ``orepack perceive IMAGE --kind ore|bin ...``.

    ``--kind ore`` needs ``--unit-mm`` and ``--marker-mm`` (``--threshold`` is the coverage
    threshold); ``--kind bin`` needs ``--bin LxW`` (``--threshold`` is the share of a cell
    that must differ from the floor). ``--json`` prints ``{"rows", "shape", "area_cells",
    "ms"}``; otherwise the matrix is drawn with ``#`` and ``.``; either alone on stdout, the
    summary line on stderr. ``--debug OUT.png`` writes
    the debug image.

    Raises:
        PerceptionError: a missing option for the kind, or any bad input (exit status 2).
    """
    from .bin import perceive_bin
    from .ore import perceive_ore

    kind = getattr(args, "kind", None)
    if kind == "ore":
        missing = [
            o
            for o, v in (("--unit-mm", args.unit_mm), ("--marker-mm", args.marker_mm))
            if v is None
        ]
        if missing:
            raise PerceptionError(
                f"--kind ore needs {' and '.join(missing)} (the cell size and the marker's "
                "side, in mm)"
            )
        if getattr(args, "bin", None):
            raise PerceptionError(
                "--bin is for --kind bin; an ore photo takes --unit-mm and --marker-mm"
            )
        res = perceive_ore(args.image, args.unit_mm, args.marker_mm, args.threshold)
    elif kind == "bin":
        if not getattr(args, "bin", None):
            raise PerceptionError("--kind bin needs --bin LxW (the floor's size in cells)")
        if args.unit_mm is not None or args.marker_mm is not None:
            raise PerceptionError(
                "--unit-mm and --marker-mm are for --kind ore; a bin photo takes --bin LxW"
            )
        res = perceive_bin(args.image, args.bin, args.threshold)
    else:
        raise PerceptionError(f"--kind must be ore or bin, not {kind!r}")

    if args.debug:
        out = Path(args.debug)
        if out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
            raise PerceptionError(f"--debug {out}: give a .png (or .jpg) file name")
        if not out.parent.exists():
            raise PerceptionError(f"--debug {out}: folder {out.parent} does not exist")
        try:
            ok = cv2.imwrite(str(out), res.debug)
        except cv2.error:
            ok = False
        if not ok:
            raise PerceptionError(f"--debug {out}: cannot write the image there")
    # stdout holds the result alone (``> file`` gives the matrix or the JSON); the summary
    # line for people goes to stderr
    *matrix, summary = res.text().splitlines()
    print(json.dumps(res.to_json()) if args.json else "\n".join(matrix))
    print(summary, file=sys.stderr)
    return 0
