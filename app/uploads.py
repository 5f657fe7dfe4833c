"""Upload checks done on the raw bytes, before any decoder sees them: size, type (PNG/JPEG
magic bytes), pixel dimensions read from the file header and, for a PNG, that its image data
inflates to no more than those dimensions hold (a 10 MB PNG whose header says 100x100 can
inflate to 10 GB, which the decoder would spend most of a minute on)."""

from __future__ import annotations

import struct
import zlib

from orepack.errors import OrepackError

from .errors import TooLarge, Unsupported

__all__ = ["image_header", "check_image", "check_png_data"]

_PNG = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, lossless...); C4 (DHT), C8 (JPG) and
# CC (DAC) share the range but are not frames.
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_header(data: bytes) -> tuple[str, int, int]:
    """``(format, width, height)`` of a PNG or JPEG from its header, without decoding.

    Raises:
        Unsupported: not a PNG or JPEG.
        OrepackError: the header is truncated or malformed.
    """
    if data.startswith(_PNG):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise OrepackError("PNG file is truncated or has no IHDR header")
        w, h = struct.unpack(">II", data[16:24])
        return "png", int(w), int(h)
    if data.startswith(b"\xff\xd8\xff"):
        i, n = 2, len(data)
        while i + 4 <= n:
            if data[i] != 0xFF:
                raise OrepackError("JPEG file is malformed (bad marker)")
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
                i += 2
                continue
            seg = struct.unpack(">H", data[i + 2 : i + 4])[0]
            if seg < 2:
                raise OrepackError("JPEG file is malformed (bad segment length)")
            if marker in _SOF:
                if i + 9 > n:
                    break
                h, w = struct.unpack(">HH", data[i + 5 : i + 9])
                return "jpeg", int(w), int(h)
            if marker == 0xDA:  # start of scan before any frame header
                break
            i += 2 + seg
        raise OrepackError("JPEG file is truncated or has no frame header")
    raise Unsupported("only PNG and JPEG images are accepted")


def check_image(data: bytes, max_bytes: int, max_side: int) -> tuple[str, int, int]:
    """Refuse an upload that is empty, too big, not PNG/JPEG or too many pixels a side."""
    if len(data) == 0:
        raise OrepackError("the uploaded file is empty")
    if len(data) > max_bytes:
        raise TooLarge(f"the upload is {len(data)} bytes; at most {max_bytes} bytes")
    fmt, w, h = image_header(data)
    if w <= 0 or h <= 0:
        raise OrepackError(f"the {fmt.upper()} header gives an empty image ({w}x{h})")
    if w > max_side or h > max_side:
        raise TooLarge(f"the image is {w}x{h} pixels; at most {max_side} pixels a side")
    if fmt == "png":
        check_png_data(data)
    return fmt, w, h


_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # PNG colour type -> samples a pixel
_ADAM7 = (
    (0, 0, 8, 8),
    (4, 0, 8, 8),
    (0, 4, 4, 8),
    (2, 0, 4, 4),
    (0, 2, 2, 4),
    (1, 0, 2, 2),
    (0, 1, 1, 2),
)


def _png_raw_size(w: int, h: int, depth: int, colour: int, interlace: int) -> int:
    """Bytes the image data of a PNG inflates to (filter byte + packed samples per row)."""
    bits = depth * _CHANNELS.get(colour, 4)

    def rows(pw: int, ph: int) -> int:
        return 0 if pw == 0 or ph == 0 else ph * (1 + (pw * bits + 7) // 8)

    if interlace != 1:
        return rows(w, h)
    return sum(
        rows((w - x0 + dx - 1) // dx if w > x0 else 0, (h - y0 + dy - 1) // dy if h > y0 else 0)
        for x0, y0, dx, dy in _ADAM7
    )


def check_png_data(data: bytes) -> None:
    """Refuse a PNG whose image data (the IDAT chunks) inflates to more than its header's
    size holds, by inflating at most that many bytes (+1) in 1 MB pieces, output dropped:
    bounded time and memory whatever the file.

    Raises:
        TooLarge: the data inflates beyond the header's size (a decompression bomb).
        OrepackError: the chunk structure is malformed.
    """
    i, n = 8, len(data)
    expected = None
    d = zlib.decompressobj()
    out = 0
    while i + 8 <= n:
        length, ctype = struct.unpack(">I4s", data[i : i + 8])
        body = data[i + 8 : i + 8 + length]
        if len(body) < length:
            raise OrepackError("PNG file is truncated (a chunk runs past the end)")
        i += 12 + length
        if ctype == b"IHDR":
            if length < 13:
                raise OrepackError("PNG file has a malformed IHDR header")
            w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", body[:13])
            expected = _png_raw_size(w, h, depth, colour, interlace)
        elif ctype == b"IDAT":
            if expected is None:
                raise OrepackError("PNG file has image data before its IHDR header")
            if d.eof:
                if body:
                    raise TooLarge("the PNG has more image data than its header's size holds")
                continue
            buf = body
            while buf and not d.eof:
                try:
                    piece = d.decompress(buf, min(1 << 20, expected + 1 - out))
                except zlib.error:
                    return  # corrupt data: the decoder refuses it (422), cheaply
                out += len(piece)
                if out > expected:
                    raise TooLarge(
                        "the PNG's image data inflates to more than its header's "
                        f"{w}x{h} pixels hold ({expected} bytes); refused before decoding"
                    )
                buf = d.unconsumed_tail
        elif ctype == b"IEND":
            break
