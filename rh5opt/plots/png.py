"""A fast PNG encoder for figure pixels.

Matplotlib hands its pixels to Pillow, whose encoder picks a filter per row and took
about 80 ms per 2040 × 1380 figure; here every row gets the "Up" filter (vectorised
with numpy) and zlib level 1, which compresses a plot as well in about 30 ms. An opaque
image is written as RGB (8 bit per channel), one with any transparency as RGBA. The
resolution is stored in the ``pHYs`` chunk, as matplotlib does. :class:`PngEncoding`
compresses in a thread, beside the drawing of the next file.
"""

from __future__ import annotations

import os
import struct
import threading
import zlib

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COLOR_TYPE = {3: 2, 4: 6}  # channels -> PNG colour type (truecolour, truecolour + alpha)
_UP_FILTER = 2
_INCHES_PER_METRE = 1 / 0.0254


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _filtered_rows(rgba: np.ndarray) -> tuple[np.ndarray, int, int, int]:
    """The Up-filtered scanlines of ``rgba`` (RGB if opaque) and its width, height, channels."""
    if rgba.dtype != np.uint8 or rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"expected (height, width, 4) uint8 pixels, got {rgba.shape} {rgba.dtype}")
    pixels = rgba if (rgba[..., 3] != 255).any() else rgba[..., :3]
    height, width, channels = pixels.shape
    rows = np.ascontiguousarray(pixels).reshape(height, width * channels)
    filtered = np.empty((height, 1 + width * channels), np.uint8)
    filtered[:, 0] = _UP_FILTER
    filtered[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=filtered[1:, 1:])  # modulo 256, as PNG's Up filter is
    return filtered, width, height, channels


def _png_file(filtered: np.ndarray, width: int, height: int, channels: int, dpi: float) -> bytes:
    header = struct.pack(">IIBBBBB", width, height, 8, _COLOR_TYPE[channels], 0, 0, 0)
    per_metre = round(dpi * _INCHES_PER_METRE)
    return b"".join((
        _SIGNATURE,
        _chunk(b"IHDR", header),
        _chunk(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1)),
        _chunk(b"IDAT", zlib.compress(filtered, 1)),
        _chunk(b"IEND", b""),
    ))


def encode_png(rgba: np.ndarray, dpi: float) -> bytes:
    """The PNG file of ``rgba (height, width, 4)`` uint8 pixels (row 0 on top) at ``dpi``."""
    return _png_file(*_filtered_rows(rgba), dpi)


class PngEncoding:
    """:func:`encode_png` in a thread: numpy's filtering and zlib release the GIL, so it
    runs beside the caller's next drawing.

    ``rgba`` must stay unchanged until :meth:`result` or :meth:`join` returns; the caller
    must call one of them (also when it gives up), so that no thread outlives the call.
    """

    def __init__(self, rgba: np.ndarray, dpi: float) -> None:
        self._outcome: list[bytes | BaseException] = []

        def encode() -> None:
            try:
                self._outcome.append(encode_png(rgba, dpi))
            except BaseException as error:  # re-raised by result()
                self._outcome.append(error)

        self._thread = threading.Thread(target=encode, name="rh5opt-png", daemon=True)
        self._thread.start()

    def join(self) -> None:
        """Wait for the encoding to end."""
        self._thread.join()

    def result(self) -> bytes:
        """The PNG file (after waiting for it); an error of the encoding is raised here."""
        self.join()
        (outcome,) = self._outcome
        if isinstance(outcome, BaseException):
            raise outcome
        return outcome


def write_png(path: str | os.PathLike[str], rgba: np.ndarray, dpi: float) -> None:
    """Write :func:`encode_png` of ``rgba`` to ``path``."""
    with open(path, "wb") as file:
        file.write(encode_png(rgba, dpi))
