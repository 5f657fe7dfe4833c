"""Reading a photo from a path, bytes (an upload) or an array, with one clear error for
anything that is not an image."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ._types import PerceptionError

__all__ = ["load_image", "ImageLike", "delta_e"]

ImageLike = str | os.PathLike | bytes | bytearray | memoryview | np.ndarray

#: Smallest side we try to read anything from.
MIN_SIDE = 32
#: Largest image accepted (pixels); OpenCV's own decoder limit guards the decoding itself.
MAX_PIXELS = 60_000_000


def delta_e(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """CIE76 colour distance between Lab colours in OpenCV's 8-bit units (L stored as
    L*255/100, a and b offset by 128), broadcast over the leading axes.

    L is scaled back so the three axes weigh as in CIE76. Computed in float32 unless ``b``
    is float64.
    """
    d = np.asarray(a, np.float32) - b
    dl, da, db = d[..., 0] * (100.0 / 255.0), d[..., 1], d[..., 2]
    return np.sqrt(dl * dl + da * da + db * db)


def _decode(data: bytes, where: str) -> np.ndarray:
    if len(data) == 0:
        raise PerceptionError(f"{where} is empty (0 bytes)")
    buf = np.frombuffer(data, dtype=np.uint8)
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    except cv2.error:  # some malformed files make the decoders raise instead of returning None
        img = None
    if img is None or img.size == 0:
        raise PerceptionError(f"{where} is not an image (cannot decode it as PNG, JPEG, ...)")
    return img


def load_image(image: Any, where: str | None = None) -> np.ndarray:
    """Return a BGR uint8 image from a path, bytes or a numpy array.

    Args:
        image: a file path (str or PathLike), the file's bytes (an upload), or an array:
            gray ``(H, W)``, BGR ``(H, W, 3)`` or BGRA ``(H, W, 4)``; uint8, or float in [0, 1].
        where: how to name the image in messages (default: the path, or "the image").

    Raises:
        PerceptionError: a missing or empty file, bytes that do not decode, an array of the
            wrong shape, or an image too small or too large.
    """
    if isinstance(image, (str, os.PathLike)):
        p = Path(image)
        where = where or str(p)
        if not p.exists():
            raise PerceptionError(f"image file not found: {p}")
        if not p.is_file():
            raise PerceptionError(f"{p} is not a file")
        try:
            data = p.read_bytes()
        except OSError as e:
            raise PerceptionError(f"cannot read {p}: {e.strerror or e}") from None
        img = _decode(data, where)
    elif isinstance(image, (bytes, bytearray, memoryview)):
        img = _decode(bytes(image), where or "the uploaded file")
    elif isinstance(image, np.ndarray):
        where = where or "the image array"
        a = image
        if a.size == 0:
            raise PerceptionError(f"{where} is empty")
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[:, :, 0]
        if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (3, 4))):
            raise PerceptionError(
                f"{where} has shape {a.shape}; expected (H, W), (H, W, 3) BGR or (H, W, 4) BGRA"
            )
        if a.dtype == np.uint8:
            pass
        elif a.dtype == np.bool_:
            a = a.astype(np.uint8) * 255
        elif np.issubdtype(a.dtype, np.floating):
            if not np.isfinite(a).all():
                raise PerceptionError(f"{where} has NaN or infinite values")
            scale = 255.0 if float(a.max(initial=0.0)) <= 1.0 else 1.0
            a = np.clip(a * scale, 0, 255).round().astype(np.uint8)
        elif np.issubdtype(a.dtype, np.integer):
            hi = 65535 if int(a.max(initial=0)) > 255 else 255
            a = np.clip(a.astype(np.float64) * (255.0 / hi), 0, 255).round().astype(np.uint8)
        else:
            raise PerceptionError(f"{where} has dtype {a.dtype}; expected uint8 or float")
        if a.ndim == 2:
            img = cv2.cvtColor(a, cv2.COLOR_GRAY2BGR)
        elif a.shape[2] == 4:
            img = cv2.cvtColor(a, cv2.COLOR_BGRA2BGR)
        else:
            img = np.ascontiguousarray(a)
    else:
        raise PerceptionError(
            f"cannot read an image from a {type(image).__name__}; pass a path, bytes or an array"
        )
    h, w = img.shape[:2]
    if min(h, w) < MIN_SIDE:
        raise PerceptionError(f"{where} is {w}x{h} pixels; too small (at least {MIN_SIDE} a side)")
    if h * w > MAX_PIXELS:
        raise PerceptionError(f"{where} is {w}x{h} pixels; too large (at most {MAX_PIXELS})")
    return img
