"""A sweep's results on disk: ``DIR/results/chunk-NNNNNN.parquet``, one Parquet file per
finished chunk, each written atomically (:mod:`omniservo.atomic`: a hidden temporary file
renamed into place), so a reader only ever sees complete chunks. Each file's schema metadata
names its chunk and the fingerprint of the sweep that wrote it.
"""

from __future__ import annotations

import re
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from omniservo.atomic import atomic_write
from omniservo.errors import OmniservoError

RESULTS = "results"
_NAME = re.compile(r"chunk-(\d{6,})\.parquet")
_FINGERPRINT = b"omniservo.sweep.fingerprint"
_CHUNK = b"omniservo.sweep.chunk"


class DatasetError(OmniservoError):
    """A results folder that cannot be read as the results of this sweep."""


def chunk_path(out: Path, c: int) -> Path:
    """The file of chunk ``c``."""
    return Path(out) / RESULTS / f"chunk-{c:06d}.parquet"


def write_chunk(out: Path, c: int, table: pa.Table, fingerprint: str) -> Path:
    """Write chunk ``c``'s rows atomically; return its path."""
    meta = dict(table.schema.metadata or {})
    meta[_FINGERPRINT] = fingerprint.encode()
    meta[_CHUNK] = str(c).encode()
    path = chunk_path(out, c)
    atomic_write(path, lambda fh: pq.write_table(table.replace_schema_metadata(meta), fh))
    return path


def finished(out: Path, fingerprint: str) -> dict[int, Path]:
    """The chunks whose complete files are in ``out/results``, by chunk number. A chunk file
    of another sweep raises :class:`DatasetError` naming it."""
    folder = Path(out) / RESULTS
    done: dict[int, Path] = {}
    if not folder.is_dir():
        return done
    for path in sorted(folder.iterdir()):
        m = _NAME.fullmatch(path.name)
        if m is None:
            continue
        try:
            meta = pq.read_schema(path).metadata or {}
        except (OSError, pa.ArrowException) as exc:
            raise DatasetError(f"{path}: not a readable Parquet file ({exc})") from None
        c = int(m.group(1))
        if meta.get(_FINGERPRINT) != fingerprint.encode() or meta.get(_CHUNK) != str(c).encode():
            raise DatasetError(
                f"{path}: written by another sweep (fingerprint differs); use --force to start over"
            )
        done[c] = path
    return done


def remove_temporaries(out: Path) -> None:
    """Delete the temporary files an interrupted write left in ``out/results``."""
    folder = Path(out) / RESULTS
    if folder.is_dir():
        for path in folder.glob(".chunk-*"):
            path.unlink(missing_ok=True)


def clear(out: Path) -> None:
    """Delete every chunk file (``--force`` on another sweep's folder)."""
    folder = Path(out) / RESULTS
    if folder.is_dir():
        for path in folder.iterdir():
            if _NAME.fullmatch(path.name) or path.name.startswith(".chunk-"):
                path.unlink()


def read(out: Path, fingerprint: str, labels: list[str]) -> pa.Table:
    """Every finished chunk as one table, ordered by variant (in ``labels``' order) and trial."""
    done = finished(out, fingerprint)
    if not done:
        raise DatasetError(f"{Path(out) / RESULTS}: no finished chunk to read")
    table = pa.concat_tables([pq.read_table(done[c]) for c in sorted(done)])
    table = table.replace_schema_metadata(None)
    order = pc.index_in(table["variant"], value_set=pa.array(labels, pa.string()))
    keyed = table.append_column("_order", order)
    return keyed.sort_by([("_order", "ascending"), ("trial", "ascending")]).drop_columns(["_order"])
