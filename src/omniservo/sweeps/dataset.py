"""A sweep's results on disk: ``DIR/results/chunk-NNNNNN.parquet``, one Parquet file per
finished chunk, each written atomically (:mod:`omniservo.atomic`: a hidden temporary file
renamed into place), so a reader only ever sees complete chunks. Each file's schema metadata
names its chunk and the fingerprint of the sweep that wrote it; its size and SHA-256 are in
the ledger (:mod:`omniservo.sweeps.ledger`), against which every read verifies it.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from omniservo.atomic import atomic_write
from omniservo.errors import OmniservoError
from omniservo.sweeps.ledger import LEDGER, Record, ledger_path, read_ledger

RESULTS = "results"
_NAME = re.compile(r"chunk-(\d{6,})\.parquet")
_FINGERPRINT = b"omniservo.sweep.fingerprint"
_CHUNK = b"omniservo.sweep.chunk"


class DatasetError(OmniservoError):
    """A results folder that cannot be read as the results of this sweep."""


class IncompleteError(DatasetError):
    """A sweep with chunks missing or damaged: ``problem`` says which; the message ends with
    the Python remedy, :attr:`cli_message` with the command line's."""

    def __init__(self, problem: str, remedy: str) -> None:
        self.problem = problem
        self.remedy = remedy
        super().__init__(f"{problem}; {remedy.format(partial='partial=True')}")

    @property
    def cli_message(self) -> str:
        return f"{self.problem}; {self.remedy.format(partial='--partial')}"


def chunk_path(out: Path, c: int) -> Path:
    """The file of chunk ``c``."""
    return Path(out) / RESULTS / f"chunk-{c:06d}.parquet"


def write_chunk(out: Path, c: int, table: pa.Table, fingerprint: str) -> Record:
    """Write chunk ``c``'s rows atomically; return its ledger record."""
    meta = dict(table.schema.metadata or {})
    meta[_FINGERPRINT] = fingerprint.encode()
    meta[_CHUNK] = str(c).encode()
    sink = pa.BufferOutputStream()
    pq.write_table(table.replace_schema_metadata(meta), sink)
    data = sink.getvalue().to_pybytes()
    atomic_write(chunk_path(out, c), lambda fh: fh.write(data))
    return Record(c, len(data), hashlib.sha256(data).hexdigest())


def _why_not(data: bytes, c: int, record: Record | None, fingerprint: str) -> str:
    """Why the bytes ``data`` of chunk ``c``'s file are not the chunk of ``record`` (empty when
    they are)."""
    if record is not None and len(data) == record.size and hashlib.sha256(data).hexdigest() == record.sha256:
        return ""
    try:
        meta = pq.read_schema(pa.BufferReader(data)).metadata or {}
    except (OSError, pa.ArrowException):
        meta = None
    if meta is not None and meta.get(_FINGERPRINT) != fingerprint.encode():
        return "written by another sweep (its fingerprint differs)"
    if meta is not None and meta.get(_CHUNK) != str(c).encode():
        other = meta.get(_CHUNK, b"?").decode("ascii", "replace")
        return f"holds chunk {other} of this sweep, not chunk {c} (a copy under another name)"
    if record is None:
        return f"not recorded in {LEDGER} (its write was cut short, or the file was put there)"
    if len(data) != record.size:
        return f"{len(data)} bytes where {record.size} were written (cut short or altered)"
    return "its contents differ from the checksum recorded when it was written (corrupted)"


@dataclass
class Survey:
    """The chunk files of a sweep against its ledger: the ``good`` ones (verified), the
    ``damaged`` ones (file and reason), the ``missing`` chunk numbers, and what made the ledger
    unusable (``ledger``, empty when it was usable)."""

    good: dict[int, Path] = field(default_factory=dict)
    damaged: dict[int, tuple[Path, str]] = field(default_factory=dict)
    missing: list[int] = field(default_factory=list)
    records: dict[int, Record] = field(default_factory=dict)
    ledger: str = ""


def _chunk_files(out: Path, chunks: int) -> dict[int, Path]:
    """The chunk files in ``out/results`` of chunks ``0 … chunks − 1`` (others are ignored)."""
    folder = Path(out) / RESULTS
    if not folder.is_dir():
        return {}
    files: dict[int, Path] = {}
    for path in sorted(folder.iterdir()):
        m = _NAME.fullmatch(path.name)
        if m is not None and int(m.group(1)) < chunks:
            files[int(m.group(1))] = path
    return files


def survey(out: Path, fingerprint: str, chunks: int, tables: dict[int, pa.Table] | None = None) -> Survey:
    """Verify every chunk file of ``out`` against the ledger (reading each file once); with
    ``tables``, also parse the good ones into it."""
    records, problem = read_ledger(out, fingerprint, chunks)
    result = Survey(records=records, ledger=problem)
    files = _chunk_files(out, chunks)
    for c in range(chunks):
        path = files.get(c)
        if path is None:
            result.missing.append(c)
            continue
        try:
            data = path.read_bytes()
        except OSError as exc:
            result.damaged[c] = (path, f"cannot be read ({exc.strerror or exc})")
            continue
        why = _why_not(data, c, records.get(c), fingerprint)
        if not why and tables is not None:
            try:
                tables[c] = pq.read_table(pa.BufferReader(data))
            except (OSError, pa.ArrowException) as exc:  # matches its checksum yet unreadable
                why = f"not a readable Parquet file ({exc})"
        if why:
            result.damaged[c] = (path, why)
        else:
            result.good[c] = path
    return result


def remove_temporaries(out: Path) -> None:
    """Delete the temporary files an interrupted write left in ``out/results``."""
    folder = Path(out) / RESULTS
    if folder.is_dir():
        for path in folder.glob(".chunk-*"):
            path.unlink(missing_ok=True)


def clear(out: Path) -> None:
    """Delete the ledger and every chunk file (``--force`` on another sweep's folder)."""
    ledger_path(out).unlink(missing_ok=True)
    folder = Path(out) / RESULTS
    if folder.is_dir():
        for path in folder.iterdir():
            if _NAME.fullmatch(path.name) or path.name.startswith(".chunk-"):
                path.unlink()


def read(
    out: Path,
    fingerprint: str,
    chunks: int,
    labels: list[str],
    partial: bool = False,
    names: dict[str, str] | None = None,
) -> pa.Table:
    """Every finished chunk as one table, ordered by variant (in ``labels``' order) and trial.
    Missing or damaged chunks raise :class:`IncompleteError` naming the first, unless
    ``partial``: then the verified chunks only (at least one). ``names`` (by label) fills the
    ``variant_name`` column of chunks written before it existed (it follows ``variant``)."""
    tables: dict[int, pa.Table] = {}
    found = survey(out, fingerprint, chunks, tables)
    if found.damaged and not partial:
        path, why = found.damaged[min(found.damaged)]
        more = len(found.damaged) - 1
        raise IncompleteError(
            f"{path}: damaged, {why}" + (f" ({more} more damaged chunks)" if more else ""),
            "rerun the same `omniservo sweep` to recompute it, or read the intact chunks with {partial}",
        )
    if found.missing and not partial:
        raise IncompleteError(
            f"{out}: the sweep is unfinished ({len(found.good)} of {chunks} chunks)",
            "rerun the same `omniservo sweep` to finish it, or read what is done with {partial}",
        )
    if not tables:
        raise DatasetError(f"{Path(out) / RESULTS}: no finished chunk to read")
    table = pa.concat_tables([tables[c] for c in sorted(tables)], promote_options="default")
    table = _with_names(table.replace_schema_metadata(None), names or {})
    order = pc.index_in(table["variant"], value_set=pa.array(labels, pa.string()))
    keyed = table.append_column("_order", order)
    return keyed.sort_by([("_order", "ascending"), ("trial", "ascending")]).drop_columns(["_order"])


def _with_names(table: pa.Table, names: dict[str, str]) -> pa.Table:
    """``table`` with a complete ``variant_name`` column after ``variant``: where a row has none
    (a chunk written before the column existed), its name from ``names``, else its label."""
    labels = table.column("variant").to_pylist()
    given = table.column("variant_name").to_pylist() if "variant_name" in table.column_names else None
    filled = [
        g if g is not None else names.get(v, v)
        for v, g in zip(labels, given or [None] * len(labels), strict=True)
    ]
    column = pa.array(filled, pa.string())
    if given is not None:
        return table.set_column(table.column_names.index("variant_name"), "variant_name", column)
    return table.add_column(table.column_names.index("variant") + 1, "variant_name", column)
