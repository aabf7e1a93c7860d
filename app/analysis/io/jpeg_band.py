"""A band of rows of a JPEG's gray image, decoded from its bitstream.

MJPEG frames are independent JPEGs, and the time of decoding one is almost all entropy
(Huffman) decoding, which runs row after row from the top and does not shrink when the
DCT is scaled down (``bench/speed.py``; figures in ``docs/benchmarks.md``). So the ROI
decode (:func:`app.analysis.io.video.iter_gray_roi_frames`) reads the compressed packets
as they are stored (OpenCV's raw mode, ``CAP_PROP_FORMAT = -1``), lowers the image height in the
frame header (SOF) to the ROI's bottom row, and decodes only the luma of those rows.
A JPEG's rows do not depend on the rows below them and its gray output is its Y
component, so the rows are those of a full gray decode (pixel-identical to
``cv2.imdecode(..., IMREAD_GRAYSCALE)``; FFmpeg's MJPEG decoder, behind
:func:`app.analysis.io.video.iter_gray_frames`, uses another inverse DCT and may differ by 1
grey level).
The decoder then finds entropy data past the last row it needs: simplejpeg (TurboJPEG
API, libjpeg-turbo inside its wheel) ignores it with ``strict=False`` where OpenCV's
libjpeg would print a warning per frame.

Rows above the ROI can be skipped when the encoder writes restart markers (a DRI segment
giving the interval I in MCUs, then RSTn markers 0xFFD0..0xFFD7 after every I MCUs of
entropy data; the Azure Kinect writes I = 450 at 1280x720 4:2:2, the phantom one MCU row
per interval). A restart resets the DC predictors and byte-aligns the data, so a run of
segments is a valid scan on its own. :func:`jpeg_restart_band` finds the markers, keeps
the segments from the last one that starts at column 0 of an MCU row at or above the
ROI's top down to the one holding the ROI's bottom MCU row, renumbers their markers from
RST0 and writes them behind the original header with the SOF height set to the rows
from that MCU row to the ROI's bottom: a small JPEG whose rows are those of the frame
(the same coefficients through the same inverse DCT). Anything it does not expect
(no DRI, interval 0, progressive, several scans, a marker missing, extra or misnumbered,
a DNL) sends the frame to the top-down decode above instead.
"""
from __future__ import annotations

import math
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from app.analysis.lazy_module import lazy_module

if TYPE_CHECKING:
    import cv2
else:
    cv2 = lazy_module("cv2")

__all__ = [
    "decode_jpeg_gray_band",
    "decode_jpeg_gray_rows",
    "jpeg_restart_band",
    "jpeg_restart_interval",
    "jpeg_sequential_sof_offset",
    "simplejpeg_module",
]


#: JPEG start-of-frame markers of Huffman-coded sequential DCT (baseline, extended).
_SEQUENTIAL_SOF = (0xC0, 0xC1)
#: Restart markers RST0 .. RST7.
_RST = tuple(bytes((0xFF, 0xD0 + n)) for n in range(8))
#: Markers without a length field.
_STANDALONE = frozenset([0x01, *range(0xD0, 0xD8)])


class _ScanHeader(NamedTuple):
    """What the restart decode needs from the markers before the first SOS."""

    sof: int  # offset of the SOF0/SOF1 marker
    width_px: int
    height_px: int
    sampling: tuple[tuple[int, int], ...]  # (H, V) of each frame component
    restart_mcus: int  # DRI interval; 0 without DRI
    n_scan_components: int
    entropy_start: int  # offset of the first entropy-coded byte of the first scan


def _scan_header(buf: np.ndarray) -> _ScanHeader | None:
    """Walk SOI .. first SOS of a sequential 8-bit JPEG; None for anything else.

    The one walk of a frame's header: :func:`jpeg_sequential_sof_offset`, the top-down
    row decode and the restart-segment decode all read its result."""
    if buf.shape[0] < 4 or buf[0] != 0xFF or buf[1] != 0xD8:
        return None
    restart, frame = 0, None
    for i, marker, length in _segments(buf):
        if marker == 0xDD:  # DRI
            if length != 4:
                return None
            restart = (int(buf[i + 4]) << 8) | int(buf[i + 5])
        elif marker == 0xDA:  # SOS
            if frame is None or length < 6:
                return None
            return frame._replace(restart_mcus=restart, n_scan_components=int(buf[i + 4]),
                                  entropy_start=i + 2 + length)
        elif 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if marker not in _SEQUENTIAL_SOF or frame is not None:
                return None
            frame = _frame_header(buf, i, length)
            if frame is None:
                return None
    return None


def _segments(buf: np.ndarray) -> Iterator[tuple[int, int, int]]:
    """``(offset, marker, length)`` of each marker segment after SOI; ends at EOI, at a
    byte that is not a marker, or at a segment that runs past the buffer."""
    n, i = buf.shape[0], 2
    while i + 4 <= n:
        if buf[i] != 0xFF:
            return
        marker = int(buf[i + 1])
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _STANDALONE:
            i += 2
            continue
        if marker == 0xD9:
            return
        length = (int(buf[i + 2]) << 8) | int(buf[i + 3])
        if i + 2 + length > n or length < 2:
            return
        yield i, marker, length
        i += 2 + length


def _frame_header(buf: np.ndarray, i: int, length: int) -> _ScanHeader | None:
    """The 8-bit sequential SOF segment at ``i`` (``None``: not one this decoder reads)."""
    if length < 8 or buf[i + 4] != 8:
        return None
    height = (int(buf[i + 5]) << 8) | int(buf[i + 6])
    width = (int(buf[i + 7]) << 8) | int(buf[i + 8])
    n_comp = int(buf[i + 9])
    if height == 0 or width == 0 or n_comp < 1 or length != 8 + 3 * n_comp:
        return None
    sampling = tuple((int(buf[i + 11 + 3 * c]) >> 4, int(buf[i + 11 + 3 * c]) & 0x0F)
                     for c in range(n_comp))
    if any(not (1 <= h <= 4 and 1 <= v <= 4) for h, v in sampling):
        return None
    return _ScanHeader(sof=i, width_px=width, height_px=height, sampling=sampling,
                       restart_mcus=0, n_scan_components=0, entropy_start=0)


def _uint8(packet: np.ndarray | bytes) -> np.ndarray:
    return packet.reshape(-1) if isinstance(packet, np.ndarray) else np.frombuffer(packet, np.uint8)


def jpeg_sequential_sof_offset(packet: np.ndarray | bytes) -> int | None:
    """Offset of the SOF0/SOF1 marker of a baseline or extended sequential 8-bit JPEG.

    Walks the marker segments from SOI to the first SOS (:func:`_scan_header`). Returns
    None for anything the header trick of :func:`decode_jpeg_gray_rows` must not touch:
    not a JPEG, progressive or lossless or arithmetic-coded, precision other than 8
    bits, height given by a DNL marker (0 in the SOF), or a truncated header.
    """
    head = _scan_header(_uint8(packet))
    return None if head is None else head.sof


def simplejpeg_module() -> Any:
    """The ``simplejpeg`` module, or ``None`` where it is not installed."""
    try:
        import simplejpeg
    except ImportError:  # optional at run time: the FFmpeg path below still works
        return None
    return simplejpeg


def decode_jpeg_gray_rows(packet: np.ndarray, rows_px: int) -> np.ndarray:
    """The top ``rows_px`` rows of a JPEG's gray (luma) image, as uint8 (rows_px, W).

    Entropy-decodes only the rows needed (see the section comment above). ``packet`` is
    a writable uint8 array holding one JPEG; its SOF height field is lowered in place.
    JPEGs the trick cannot serve (progressive, arithmetic, DNL) are decoded whole and
    cut. Raises ValueError if simplejpeg is missing or the data is not a decodable JPEG,
    or if ``rows_px`` is not in [1, image height].
    """
    buf = packet.reshape(-1)
    return _decode_gray_rows(buf, rows_px, _scan_header(buf))


def _check_rows(rows_px: int, height: int) -> None:
    if not 1 <= rows_px <= height:
        raise ValueError(f"rows_px must be in [1, {height}] (the image height), got {rows_px}")


def _decode_gray_rows(buf: np.ndarray, rows_px: int, head: _ScanHeader | None) -> np.ndarray:
    """:func:`decode_jpeg_gray_rows` with the header already walked (``None``: not a
    sequential 8-bit JPEG)."""
    sj = simplejpeg_module()
    if sj is None:
        raise ValueError("decode_jpeg_gray_rows needs the simplejpeg package")
    sof = None if head is None else head.sof
    if sof is None:
        whole = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        if whole is None:
            raise ValueError("the packet is not a decodable JPEG")
        _check_rows(rows_px, whole.shape[0])
        return whole[:rows_px]
    height = (int(buf[sof + 5]) << 8) | int(buf[sof + 6])
    _check_rows(rows_px, height)
    if rows_px < height:
        buf[sof + 5], buf[sof + 6] = rows_px >> 8, rows_px & 0xFF
    try:
        gray = sj.decode_jpeg(buf, colorspace="GRAY", strict=False)
    finally:
        if rows_px < height:
            buf[sof + 5], buf[sof + 6] = height >> 8, height & 0xFF
    return gray[:, :, 0]


def jpeg_restart_interval(packet: np.ndarray | bytes) -> int | None:
    """The restart interval (MCUs) of a sequential 8-bit JPEG, None without DRI or with 0."""
    head = _scan_header(_uint8(packet))
    return head.restart_mcus if head is not None and head.restart_mcus > 0 else None


def jpeg_restart_band(packet: np.ndarray | bytes, y0_px: int, y1_px: int
                      ) -> tuple[bytes, int, bool] | None:
    """A smaller JPEG holding rows ``[y0_px, y1_px)`` of ``packet``, built from its restart
    segments (see the section comment), or None when the packet does not allow it.

    Returns ``(jpeg, row_offset, exact)``: rows ``row_offset .. row_offset + y1_px - y0_px``
    of the small JPEG's image are the requested rows; ``exact`` is True when its last
    segment ends with its last MCU (no entropy data left over, so a decoder may be strict).
    Only one interleaved scan (or a one-component image) is accepted; the markers are found
    with numpy over the entropy data (0xFF there is stuffed as FF00, so FF followed by
    anything but 00 or FF is a marker), and their count and numbering must be those the
    DRI interval and the image size give, with EOI after the last. Raises ValueError for
    rows outside the image.
    """
    buf = _uint8(packet)
    head = _scan_header(buf)
    if head is None or head.restart_mcus <= 0:
        return None
    if not 0 <= y0_px < y1_px <= head.height_px:
        raise ValueError(f"need 0 <= y0_px < y1_px <= {head.height_px}, got {y0_px}, {y1_px}")
    return _restart_band(buf, head, y0_px, y1_px)


def _restart_band(buf: np.ndarray, head: _ScanHeader, y0_px: int, y1_px: int
                  ) -> tuple[bytes, int, bool] | None:
    """:func:`jpeg_restart_band` once the header is parsed and the rows checked."""
    n_comp = len(head.sampling)
    if head.restart_mcus <= 0 or head.n_scan_components != n_comp:  # several scans
        return None
    if n_comp == 1:
        mcu_w_px = mcu_h_px = 8  # a one-component scan's MCU is one block
    else:
        mcu_w_px = 8 * max(h for h, _ in head.sampling)
        mcu_h_px = 8 * max(v for _, v in head.sampling)
    interval = head.restart_mcus
    per_row = -(-head.width_px // mcu_w_px)
    n_mcus = per_row * -(-head.height_px // mcu_h_px)
    n_segments = -(-n_mcus // interval)

    start = head.entropy_start
    body = buf[start:]
    ff = np.flatnonzero(body[:-1] == 0xFF)
    after = body[ff + 1]
    is_marker = (after != 0x00) & (after != 0xFF)
    codes = after[is_marker]
    if codes.shape[0] < n_segments or codes[n_segments - 1] != 0xD9:
        return None
    if not np.array_equal(codes[:n_segments - 1], 0xD0 + np.arange(n_segments - 1) % 8):
        return None
    ends = (ff[is_marker][:n_segments] + start).tolist()

    first_row, last_row = y0_px // mcu_h_px, (y1_px - 1) // mcu_h_px
    step = per_row // math.gcd(interval, per_row)  # segments starting at column 0: k % step == 0
    k0 = (first_row * per_row // (step * interval)) * step
    k1 = min(((last_row + 1) * per_row - 1) // interval, n_segments - 1)
    top_row = k0 * interval // per_row
    parts: list[Any] = [buf[:head.sof + 5], (y1_px - top_row * mcu_h_px).to_bytes(2, "big"),
             buf[head.sof + 7:start], buf[(ends[k0 - 1] + 2 if k0 else start):ends[k0]]]
    for j, k in enumerate(range(k0 + 1, k1 + 1)):
        parts.append(_RST[j % 8])
        parts.append(buf[ends[k - 1] + 2:ends[k]])
    parts.append(b"\xff\xd9")
    exact = min((k1 + 1) * interval, n_mcus) == (last_row + 1) * per_row
    return b"".join(parts), y0_px - top_row * mcu_h_px, exact


def decode_jpeg_gray_band(packet: np.ndarray, y0_px: int, y1_px: int) -> np.ndarray:
    """Rows ``[y0_px, y1_px)`` of a JPEG's gray (luma) image, as uint8 (y1 - y0, W).

    With restart markers only the MCU rows from the last restart at a row start above
    ``y0_px`` down to ``y1_px`` are entropy-decoded (:func:`jpeg_restart_band`); otherwise,
    or if that small JPEG fails to decode, rows 0 .. ``y1_px`` are
    (:func:`decode_jpeg_gray_rows`). Either way the rows are those of
    ``cv2.imdecode(packet, IMREAD_GRAYSCALE)``. Raises ValueError like
    :func:`decode_jpeg_gray_rows`, and for ``y0_px`` not in ``[0, y1_px)``.
    """
    if not 0 <= y0_px < y1_px:
        raise ValueError(f"need 0 <= y0_px < y1_px, got {y0_px}, {y1_px}")
    sj = simplejpeg_module()
    buf = packet.reshape(-1)
    head = _scan_header(buf) if sj is not None else None
    if head is not None and y1_px <= head.height_px:
        band = _restart_band(buf, head, y0_px, y1_px)
        if band is not None:
            data, offset, exact = band
            try:
                gray = sj.decode_jpeg(data, colorspace="GRAY", strict=exact)
            except ValueError:  # fall back to the top-down decode
                gray = None
            if gray is not None and gray.shape[:2] == (offset + y1_px - y0_px, head.width_px):
                return gray[offset:, :, 0]
    return _decode_gray_rows(buf, y1_px, head)[y0_px:]
