"""Ores, ore libraries and instances: the JSON formats of docs/architecture.md, validation, rotations
and a seeded generator of random irregular ores.

Conventions (docs/architecture.md): an ore matrix ``m`` of shape ``(h, w)`` is the tight bounding box of
the ore (at least one 1 in its first/last row and column); rotation ``k`` is
``numpy.rot90(m, k)``. Empty border rows/columns in a file are **trimmed** on load (the
reference point is then the upper-left corner of the tight box); every other defect is refused
with a :class:`LibraryError` naming the ore and the problem.

Why this file is long: the ore, library and instance types and their JSON validation are
one format; split apart, each half would need the other's checks.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._jsonio import read_json
from ._resources import data_dir
from .errors import OrepackError

__all__ = [
    "LibraryError",
    "Ore",
    "Library",
    "Instance",
    "SAMPLE_DIR",
    "load_library",
    "load_instances",
    "resolve_instance",
    "parse_bin",
    "random_ore",
    "random_library",
]

#: Folder of the sample libraries (``sample_libraries/`` at the repository root, package data
#: ``orepack/sample_libraries`` in the wheel; see :mod:`orepack._resources`).
SAMPLE_DIR = data_dir("orepack", "sample_libraries")


class LibraryError(OrepackError):
    """A library, instance or ore file is malformed. The message names what and where."""


def _matrix_from_rows(rows: Sequence[str] | np.ndarray, where: str) -> np.ndarray:
    if isinstance(rows, np.ndarray):
        m = np.asarray(rows)
        if m.ndim != 2:
            raise LibraryError(f"{where}: matrix must be 2-D, got shape {m.shape}")
        if not np.isin(m, (0, 1)).all():
            raise LibraryError(f"{where}: matrix values must be 0 or 1")
        m = m.astype(np.uint8)
    else:
        if isinstance(rows, str) or not isinstance(rows, Sequence) or len(rows) == 0:
            raise LibraryError(f"{where}: 'rows' must be a non-empty list of strings of 0/1")
        width = None
        out = []
        for i, r in enumerate(rows):
            if not isinstance(r, str):
                raise LibraryError(f"{where}: row {i} is not a string")
            bad = set(r) - {"0", "1"}
            if bad:
                raise LibraryError(
                    f"{where}: row {i} has characters other than 0/1: {''.join(sorted(bad))!r}"
                )
            if width is None:
                width = len(r)
            elif len(r) != width:
                raise LibraryError(
                    f"{where}: ragged rows (row 0 has {width} cells, row {i} has {len(r)})"
                )
            out.append([c == "1" for c in r])
        m = np.array(out, dtype=np.uint8)
        if m.size == 0:
            raise LibraryError(f"{where}: empty ore")
    if m.sum() == 0:
        raise LibraryError(f"{where}: empty ore (no cell is 1)")
    return trim(m)


def trim(m: np.ndarray) -> np.ndarray:
    """Crop a binary matrix to its tight bounding box."""
    rows = np.flatnonzero(m.any(axis=1))
    cols = np.flatnonzero(m.any(axis=0))
    return np.ascontiguousarray(m[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1])


@dataclass(frozen=True, eq=False)
class Ore:
    """One ore type: a binary matrix (tight bounding box) and its metadata."""

    id: str
    matrix: np.ndarray  # (h, w) uint8, tight box
    kind: str = "irregular"
    train_only: bool = False

    @classmethod
    def from_rows(
        cls, id: str, rows: Sequence[str] | np.ndarray, kind: str = "irregular", train_only=False
    ) -> Ore:
        """Build an ore from rows of '0'/'1' (or a 0/1 array); trims empty borders."""
        if not isinstance(id, str) or not id.strip():
            raise LibraryError("ore id must be a non-empty string")
        m = _matrix_from_rows(rows, f"ore {id!r}")
        m.setflags(write=False)
        return cls(id=id, matrix=m, kind=str(kind), train_only=bool(train_only))

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.matrix.shape[0]), int(self.matrix.shape[1])

    @property
    def area(self) -> int:
        return int(self.matrix.sum())

    @property
    def rows(self) -> list[str]:
        return ["".join("1" if v else "0" for v in r) for r in self.matrix]

    def rotation(self, k: int) -> np.ndarray:
        """Rotation k (counter-clockwise k*90 degrees), ``numpy.rot90(m, k)``."""
        return np.ascontiguousarray(np.rot90(self.matrix, k))

    def rotations(self) -> list[np.ndarray]:
        return [self.rotation(k) for k in range(4)]

    def unique_rotations(self) -> np.ndarray:
        """(4,) bool: rotation k differs from every earlier rotation of this ore."""
        return unique_rotations(self.matrix)

    def fits_bin(self, L: int, W: int) -> bool:
        """True if some rotation's bounding box fits an empty L x W bin."""
        h, w = self.shape
        return (h <= L and w <= W) or (w <= L and h <= W)

    def to_json(self) -> dict:
        return {"id": self.id, "kind": self.kind, "train_only": self.train_only, "rows": self.rows}


def unique_rotations(m: np.ndarray) -> np.ndarray:
    """(4,) bool for a matrix: rotation k is not equal to an earlier rotation."""
    rots = [np.rot90(m, k) for k in range(4)]
    out = np.ones(4, dtype=bool)
    for k in range(1, 4):
        for j in range(k):
            if rots[k].shape == rots[j].shape and np.array_equal(rots[k], rots[j]):
                out[k] = False
                break
    return out


def parse_bin(text: str | Sequence[int]) -> tuple[int, int]:
    """Parse a bin size 'LxW' (or a pair) into ``(L, W)``; both in 1..512."""
    if isinstance(text, str):
        parts = [p.strip() for p in text.lower().replace("×", "x").split("x")]
        # ASCII digits only: str.isdigit() accepts '²', '١٢' and '２０' too
        if len(parts) != 2 or not all(p.isascii() and p.isdigit() for p in parts):
            raise LibraryError(f"bin size {text!r} is not of the form LxW (for example 20x20)")
        if max(len(p) for p in parts) > 6:  # int() of 4,300+ digits raises ValueError
            raise LibraryError(f"bin size {text!r} out of range (1..512 each)")
        L, W = int(parts[0]), int(parts[1])
    else:
        if len(text) != 2:
            raise LibraryError(f"bin size {text!r} must have two numbers")
        L, W = int(text[0]), int(text[1])
    if not (1 <= L <= 512 and 1 <= W <= 512):
        raise LibraryError(f"bin size {L}x{W} out of range (1..512 each)")
    return L, W


@dataclass(frozen=True, eq=False)
class Library:
    """A named set of ore types with a unit standard length and named bin sizes."""

    name: str
    ores: tuple[Ore, ...]
    unit_length_mm: float = 40.0
    bins: dict[str, tuple[int, int]] = field(default_factory=lambda: {"default": (20, 20)})
    source: str | None = None  # file it was loaded from, if any

    def __post_init__(self):
        seen = set()
        for o in self.ores:
            if o.id in seen:
                raise LibraryError(f"library {self.name!r}: duplicate ore id {o.id!r}")
            seen.add(o.id)
        if not self.ores:
            raise LibraryError(f"library {self.name!r}: no ores")

    def __getitem__(self, ore_id: str) -> Ore:
        for o in self.ores:
            if o.id == ore_id:
                return o
        raise LibraryError(f"library {self.name!r} has no ore {ore_id!r}")

    def __contains__(self, ore_id: str) -> bool:
        return any(o.id == ore_id for o in self.ores)

    @property
    def ids(self) -> list[str]:
        return [o.id for o in self.ores]

    @property
    def default_bin(self) -> tuple[int, int]:
        return self.bins.get("default") or next(iter(self.bins.values()))

    def test_ores(self) -> list[Ore]:
        """The ores not marked train_only."""
        return [o for o in self.ores if not o.train_only]

    def check_bin(self, L: int, W: int, ore_ids: Iterable[str] | None = None) -> None:
        """Refuse an ore that fits the L x W bin in no rotation."""
        ores = self.ores if ore_ids is None else [self[i] for i in ore_ids]
        for o in ores:
            if not o.fits_bin(L, W):
                raise LibraryError(
                    f"ore {o.id!r} ({o.shape[0]}x{o.shape[1]}) is larger than the bin {L}x{W}"
                )

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "unit_length_mm": self.unit_length_mm,
            "bins": {k: list(v) for k, v in self.bins.items()},
            "ores": [o.to_json() for o in self.ores],
        }

    def content_hash(self) -> str:
        """sha256 of the ores' ids and matrices (not of names or metadata formatting)."""
        h = hashlib.sha256()
        for o in self.ores:
            h.update(o.id.encode())
            h.update(b":" + ";".join(o.rows).encode() + b"\n")
        return h.hexdigest()[:16]

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def from_json(cls, data: dict, source: str | None = None) -> Library:
        where = source or "library"
        if not isinstance(data, dict):
            raise LibraryError(f"{where}: top level must be a JSON object")
        name = data.get("name")
        if not isinstance(name, str) or not name:
            raise LibraryError(f"{where}: missing 'name'")
        ores_data = data.get("ores")
        if not isinstance(ores_data, list) or not ores_data:
            raise LibraryError(f"{where}: 'ores' must be a non-empty list")
        ores = []
        for i, od in enumerate(ores_data):
            if not isinstance(od, dict) or "id" not in od or "rows" not in od:
                raise LibraryError(f"{where}: ore #{i} needs 'id' and 'rows'")
            try:
                ores.append(
                    Ore.from_rows(
                        str(od["id"]),
                        od["rows"],
                        kind=od.get("kind", "irregular"),
                        train_only=od.get("train_only", False),
                    )
                )
            except LibraryError as e:
                raise LibraryError(f"{where}: {e}") from None
        bins_raw = data.get("bins", {"default": [20, 20]})
        if not isinstance(bins_raw, dict) or not bins_raw:
            raise LibraryError(f"{where}: 'bins' must be an object of name -> [L, W]")
        try:
            bins = {str(k): parse_bin(v) for k, v in bins_raw.items()}
        except (LibraryError, TypeError, ValueError) as e:
            raise LibraryError(f"{where}: bad bin size: {e}") from None
        unit = data.get("unit_length_mm", 40.0)
        if not isinstance(unit, int | float) or unit <= 0:
            raise LibraryError(f"{where}: 'unit_length_mm' must be a positive number")
        lib = cls(name=name, ores=tuple(ores), unit_length_mm=float(unit), bins=bins, source=source)
        for bname, (L, W) in bins.items():
            try:
                lib.check_bin(L, W, [o.id for o in lib.test_ores()] or None)
            except LibraryError as e:
                raise LibraryError(f"{where}: bin {bname!r}: {e}") from None
        return lib


@dataclass(frozen=True)
class Instance:
    """A test instance: a pool of ore types of one library and a bin size."""

    id: str
    library: str
    ores: tuple[str, ...]
    bin: tuple[int, int]

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "library": self.library,
            "ores": list(self.ores),
            "bin": list(self.bin),
        }


def sample_names() -> list[str]:
    """Names of the sample libraries (files in the package's data folder)."""
    return sorted(p.stem for p in SAMPLE_DIR.glob("*.json") if not p.stem.startswith("instances"))


_LIB_CACHE: dict[tuple[str, float], Library] = {}


def load_library(name_or_path: str | Path | Library) -> Library:
    """Load a sample library by name (``library1``) or any library JSON file.

    Raises:
        LibraryError: the name is unknown, or the file is missing or malformed.
    """
    if isinstance(name_or_path, Library):
        return name_or_path
    s = str(name_or_path)
    p = Path(s)
    if not s.endswith(".json") and "/" not in s and not p.exists():
        p = SAMPLE_DIR / f"{s}.json"
        if not p.exists():
            raise LibraryError(
                f"unknown library {s!r}: not a file and not one of {', '.join(sample_names())}"
            )
    try:
        key = (str(p.resolve()), p.stat().st_mtime)
    except FileNotFoundError:
        raise LibraryError(f"{p}: no such file") from None
    if key not in _LIB_CACHE:
        _LIB_CACHE[key] = Library.from_json(read_json(p, LibraryError), source=str(p))
    return _LIB_CACHE[key]


def load_instances(path: str | Path | None = None) -> dict[str, Instance]:
    """Load instances (default: the package's ``instances.json``), validated against their
    libraries."""
    p = Path(path) if path else SAMPLE_DIR / "instances.json"
    data = read_json(p, LibraryError)
    if not isinstance(data, dict) or not isinstance(data.get("instances"), list):
        raise LibraryError(f"{p}: expected an object with a list 'instances'")
    out: dict[str, Instance] = {}
    for i, d in enumerate(data["instances"]):
        if not isinstance(d, dict) or not {"id", "library", "ores", "bin"} <= d.keys():
            raise LibraryError(f"{p}: instance #{i} needs 'id', 'library', 'ores', 'bin'")
        iid = str(d["id"])
        if iid in out:
            raise LibraryError(f"{p}: duplicate instance id {iid!r}")
        lib = load_library(d["library"])
        for oid in d["ores"]:
            if oid not in lib:
                raise LibraryError(f"{p}: instance {iid!r}: unknown ore id {oid!r} in {lib.name!r}")
        L, W = parse_bin(d["bin"])
        try:
            lib.check_bin(L, W, d["ores"])
        except LibraryError as e:
            raise LibraryError(f"{p}: instance {iid!r}: {e}") from None
        out[iid] = Instance(id=iid, library=lib.name, ores=tuple(d["ores"]), bin=(L, W))
    return out


def resolve_instance(
    library: str | Path | Library,
    instance: str | Instance | None = None,
    bin: str | Sequence[int] | None = None,
) -> tuple[Library, tuple[Ore, ...], tuple[int, int], str | None]:
    """Resolve (library, instance, bin) into the library, the pool of ores, the bin size and
    the instance id. Without an instance the pool is every ore of the library (training pools
    include ``train_only`` ores)."""
    lib = load_library(library)
    inst: Instance | None
    if instance is None or instance == "":
        inst = None
    elif isinstance(instance, Instance):
        inst = instance
    else:
        insts = load_instances()
        if instance not in insts:
            own = [i for i, v in insts.items() if v.library == lib.name]
            raise LibraryError(
                f"unknown instance {instance!r} in library {lib.name!r}; its instances: "
                + ", ".join(own)
                if own
                else f"unknown instance {instance!r}: library {lib.name!r} has no instances "
                "(leave the instance out to play its whole pool)"
            )
        inst = insts[instance]
    if inst is not None and inst.library != lib.name:
        raise LibraryError(
            f"instance {inst.id!r} belongs to library {inst.library!r}, not {lib.name!r}"
        )
    pool = tuple(lib[i] for i in inst.ores) if inst else lib.ores
    if bin is not None:
        size = parse_bin(bin)
    elif inst is not None:
        size = inst.bin
    else:
        size = lib.default_bin
    lib.check_bin(*size, [o.id for o in pool])
    return lib, pool, size, inst.id if inst else None


# ---------------------------------------------------------------------------- generator


def _rasterize_polygon(poly: np.ndarray, h: int, w: int, coverage: float = 0.5) -> np.ndarray:
    """Rasterize a polygon (N,2 in cell units, x=row, y=col) by supersampled coverage."""
    ss = 4
    ys, xs = np.meshgrid((np.arange(w * ss) + 0.5) / ss, (np.arange(h * ss) + 0.5) / ss)
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1)
    inside = _points_in_polygon(pts, poly).reshape(h * ss, w * ss)
    cov = inside.reshape(h, ss, w, ss).mean(axis=(1, 3))
    return (cov >= coverage).astype(np.uint8)


def _points_in_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    x, y = pts[:, 0], pts[:, 1]
    inside = np.zeros(len(pts), dtype=bool)
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        cond = (y1 > y) != (y2 > y)
        xint = x1 + (y - y1) * (x2 - x1) / (y2 - y1 + 1e-12)
        inside ^= cond & (x < xint)
    return inside


def _largest_component(m: np.ndarray) -> np.ndarray:
    """Keep the largest 4-connected component (ores are one piece)."""
    import cv2

    n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=4)
    if n <= 2:
        return m
    sizes = np.bincount(lab.ravel())[1:]
    return (lab == 1 + int(np.argmax(sizes))).astype(np.uint8)


def random_ore(
    rng: np.random.Generator | int | None,
    size: tuple[int, int] = (4, 4),
    convex: bool | None = None,
    id: str = "R",
    min_fill: float = 0.35,
) -> Ore:
    """A random irregular ore whose box is at most ``size`` (h, w) cells.

    A star-shaped outline (radius noise around a centre) is rasterized on the grid; with
    ``convex=True`` its convex hull is used, with ``convex=False`` one or two notches are cut
    so the ore is non-convex. Seeded: the same ``rng`` seed gives the same ore.
    """
    rng = np.random.default_rng(rng)
    if convex is None:
        convex = bool(rng.random() < 0.5)
    H, Wd = size
    for _ in range(100):
        h = int(rng.integers(max(1, (H + 1) // 2), H + 1))
        w = int(rng.integers(max(1, (Wd + 1) // 2), Wd + 1))
        n = int(rng.integers(5, 11))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(0.55, 1.0, n)
        poly = np.stack([h / 2 + rad * np.cos(ang) * h / 2, w / 2 + rad * np.sin(ang) * w / 2], 1)
        if convex:
            poly = _convex_hull(poly)
        m = _rasterize_polygon(poly, h, w)
        if not convex and m.sum() >= 4:
            for _ in range(int(rng.integers(1, 3))):
                # notch: clear a cell on the border that keeps the ore in one piece
                border = [
                    (i, j)
                    for i in range(h)
                    for j in range(w)
                    if m[i, j] and (i in (0, h - 1) or j in (0, w - 1))
                ]
                if border:
                    i, j = border[int(rng.integers(len(border)))]
                    m[i, j] = 0
        if m.sum() == 0:
            continue
        m = _largest_component(m)
        if m.sum() / m.size < min_fill and m.size > 2:
            continue
        return Ore.from_rows(id, m, kind="irregular")
    return Ore.from_rows(id, np.ones((max(1, H // 2), max(1, Wd // 2)), np.uint8), kind="rectangle")


def _convex_hull(p: np.ndarray) -> np.ndarray:
    pts = sorted(map(tuple, p))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for q in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    for q in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return np.array(lower[:-1] + upper[:-1])


def random_library(
    seed: int,
    n: int = 8,
    size: tuple[int, int] = (5, 5),
    name: str = "random",
    bin: tuple[int, int] = (20, 20),
) -> Library:
    """A library of ``n`` random irregular ores (distinct matrices), for tests and demos."""
    rng = np.random.default_rng(seed)
    ores: list[Ore] = []
    seen: set[bytes] = set()
    while len(ores) < n:
        o = random_ore(rng, size, id=f"{name}-{len(ores) + 1:02d}")
        key = o.matrix.tobytes() + bytes(o.shape)
        if key in seen:
            continue
        seen.add(key)
        ores.append(o)
    return Library(name=name, ores=tuple(ores), bins={"default": bin})
