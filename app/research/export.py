"""Cohort exports as byte streams: CSV (RFC 4180) and Parquet (Apache Arrow's writer).

Both take an iterator of :class:`CohortRow` and yield the file in pieces, one batch
of ``BATCH_ROWS`` rows at a time, so an export of any size holds one batch in memory.
The columns are :data:`COLUMNS`, in that order, in both formats.
"""
from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Iterator
from functools import cache
from itertools import islice
from typing import TYPE_CHECKING, Any

from app.research.schemas import RATING_COLUMNS, CohortRow

if TYPE_CHECKING:
    import pyarrow as pa

BATCH_ROWS = 2000
COLUMNS: tuple[str, ...] = tuple(CohortRow.model_fields)


@cache
def arrow_schema() -> pa.Schema:
    """Typed Parquet columns (nullable where the row's field is). Arrow is imported here,
    at the first Parquet export, so the API does not hold it until one is asked for."""
    import pyarrow as pa

    schema = pa.schema([
        ("pseudonym", pa.string()), ("site_code", pa.string()), ("session_ref", pa.string()),
        ("acquired_on", pa.date32()), ("limb", pa.string()), ("method", pa.string()),
        ("verdict", pa.string()), ("dominant_frequency_hz", pa.float64()),
        ("peak_to_peak_mm", pa.float64()), ("rms_mm", pa.float64()), ("usable_s", pa.float64()),
        ("n_windows", pa.int32()), ("n_windows_total", pa.int32()), ("limited", pa.bool_()),
        ("detection_limit_mm", pa.float64()), ("frequency_iqr_hz", pa.float64()),
        ("peak_to_peak_iqr_mm", pa.float64()), ("algorithm_version", pa.string()),
        ("reference_frequency_hz", pa.float64()), ("reference_peak_to_peak_mm", pa.float64()),
        ("reference_verdict", pa.string()), ("task", pa.string()),
        ("medication_state", pa.string()),
        ("hours_since_dose_h", pa.float64()), ("stimulation", pa.string()),
        ("wrist_depth_m", pa.float64()), ("video_codec", pa.string()),
        *((column, pa.float64()) for column in RATING_COLUMNS.values()),
    ])
    assert tuple(schema.names) == COLUMNS, "the Parquet schema must follow CohortRow"
    return schema


def __getattr__(name: str) -> Any:
    """``ARROW_SCHEMA``: :func:`arrow_schema`, built when first read (PEP 562)."""
    if name == "ARROW_SCHEMA":
        return arrow_schema()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

CSV_MEDIA_TYPE = "text/csv; charset=utf-8; header=present"
PARQUET_MEDIA_TYPE = "application/vnd.apache.parquet"


def _batches(rows: Iterable[CohortRow]) -> Iterator[list[CohortRow]]:
    iterator = iter(rows)
    while batch := list(islice(iterator, BATCH_ROWS)):
        yield batch


def _csv_value(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    return value.isoformat() if hasattr(value, "isoformat") else value


def csv_chunks(rows: Iterable[CohortRow]) -> Iterator[bytes]:
    """RFC 4180 CSV: a header line, CRLF line ends, quotes where needed; empty = null."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\r\n")
    writer.writerow(COLUMNS)
    for batch in _batches(rows):
        writer.writerows([_csv_value(getattr(r, c)) for c in COLUMNS] for r in batch)
        yield buffer.getvalue().encode("utf-8")
        buffer.seek(0)
        buffer.truncate()
    if buffer.tell():
        yield buffer.getvalue().encode("utf-8")


class _Chunks(io.RawIOBase):
    """A write-only file collecting what the Parquet writer writes, drained per batch."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.position = 0

    def writable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        block = bytes(data)
        self.parts.append(block)
        self.position += len(block)
        return len(block)

    def tell(self) -> int:
        return self.position

    def drain(self) -> bytes:
        out, self.parts = b"".join(self.parts), []
        return out


def parquet_chunks(rows: Iterable[CohortRow]) -> Iterator[bytes]:
    """A Parquet file, one row group per batch (the footer comes last)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = arrow_schema()
    sink = _Chunks()
    with pq.ParquetWriter(sink, schema) as writer:
        for batch in _batches(rows):
            columns = {c: [getattr(r, c) for r in batch] for c in COLUMNS}
            writer.write_table(pa.Table.from_pydict(columns, schema=schema))
            yield sink.drain()
        if sink.tell() == 0:  # no rows: write the schema only
            writer.write_table(schema.empty_table())
    yield sink.drain()
