"""Sweep output files: one row of :data:`~.points.COLUMNS` per point, written the moment
it arrives, so that an interrupted sweep loses nothing and resumes where it stopped.

* ``FILE.csv``: appended and flushed (fsync) row by row; a line cut by an interrupt is
  dropped when the sweep resumes;
* ``FILE.parquet``: each row is an atomically written part file in ``FILE.parquet.parts/``
  (a single parquet file cannot be appended to); when the sweep ends the parts and any
  earlier ``FILE.parquet`` are consolidated into ``FILE.parquet`` and the parts removed.

At the end the output is rewritten in the order of the points (rows of other points already
in the file are kept, after them). pyarrow is imported only for parquet files.
"""

from __future__ import annotations

import csv
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from ...checks import fail
from .points import COLUMNS

#: a table of output columns: ((name, type), ...) (:data:`~.points.COLUMNS` by default)
Columns = tuple[tuple[str, type], ...]

#: the output file types, by suffix
SUFFIXES: tuple[str, ...] = (".csv", ".parquet")


class Sink(Protocol):
    """An output file of a sweep."""

    def finished_keys(self) -> set[str]:
        """Keys of the points already in the output."""
        ...

    def read(self) -> list[dict[str, Any]]:
        """The rows in the output, typed as in :data:`~.points.COLUMNS`."""
        ...

    def write(self, row: Mapping[str, Any]) -> None:
        """Add one row, durably."""
        ...

    def close(self) -> None:
        """Release the file (rows written so far stay)."""
        ...

    def finish(self, order: Mapping[str, int]) -> None:
        """Rewrite the output in the order ``order`` ({key: position}) of the points."""
        ...


def _convert(value: str, kind: type) -> Any:
    if value == "":
        return "" if kind is str else None
    if kind is bool:
        return value == "True"
    if kind is int:
        return int(value)
    if kind is float:
        return float(value)
    return value


def _to_text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _ordered(rows: list[dict[str, Any]], order: Mapping[str, int]) -> list[dict[str, Any]]:
    """``rows`` without repeated keys (the first kept), in the order of the points, rows of
    other points last."""
    first: dict[str, int] = {}
    for i, r in enumerate(rows):
        first.setdefault(r["key"], i)
    n = len(order)
    idx = sorted(first.values(), key=lambda i: (order.get(rows[i]["key"], n), i))
    return [rows[i] for i in idx]


class CsvSink:
    """A CSV output appended row by row (flushed and fsynced), with the columns
    ``columns``."""

    def __init__(self, path: Path, columns: Columns = COLUMNS) -> None:
        self.path = path
        self.columns = columns
        self.names = tuple(n for n, _ in columns)
        self._fh: Any = None
        self._writer: Any = None

    def finished_keys(self) -> set[str]:
        """Keys of the rows in the file (a last line cut short is dropped first)."""
        if not self.path.is_file():
            return set()
        self._repair()
        return {r["key"] for r in self.read()}

    def _repair(self) -> None:
        """Drop a last line cut short by an interrupt."""
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            with open(self.path, "r+b") as fh:
                fh.truncate(data.rfind(b"\n") + 1)

    def read(self) -> list[dict[str, Any]]:
        """The complete rows of the file; InvalidValueError if it is not a sweep output."""
        if not self.path.is_file() or self.path.stat().st_size == 0:
            return []
        with open(self.path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                return []
            if tuple(header) != self.names:
                fail("out", "a new file or a sweep output with the columns of this version",
                     str(self.path))
            rows = []
            for line in reader:
                if len(line) != len(self.columns):
                    continue
                rows.append({n: _convert(v, k) for (n, k), v in zip(self.columns, line,
                                                                     strict=True)})
        return rows

    def write(self, row: Mapping[str, Any]) -> None:
        """Append one row (the header first into a new file), flushed and fsynced."""
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            new = not self.path.is_file() or self.path.stat().st_size == 0
            self._fh = open(self.path, "a", newline="", encoding="utf-8")
            self._writer = csv.writer(self._fh)
            if new:
                self._writer.writerow(self.names)
        self._writer.writerow([_to_text(row.get(n)) for n in self.names])
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        """Close the file."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def finish(self, order: Mapping[str, int]) -> None:
        """Rewrite the file in the order of the points (atomically)."""
        self.close()
        rows = _ordered(self.read(), order)
        if not rows:
            return
        tmp = self.path.with_name(f".{self.path.name}.tmp{os.getpid()}")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(self.names)
            for r in rows:
                w.writerow([_to_text(r.get(n)) for n in self.names])
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)


def _arrow_schema(columns: Columns) -> Any:
    import pyarrow as pa

    kinds = {str: pa.string(), float: pa.float64(), int: pa.int64(), bool: pa.bool_()}
    return pa.schema([(n, kinds[k]) for n, k in columns])


class ParquetSink:
    """A parquet output: one part file per row in ``FILE.parquet.parts/`` while the sweep
    runs, consolidated into ``FILE.parquet`` at the end, with the columns ``columns``.
    Needs pyarrow (ImportError)."""

    def __init__(self, path: Path, columns: Columns = COLUMNS) -> None:
        try:
            import pyarrow  # noqa: F401
        except ImportError as exc:
            raise ImportError("writing parquet needs pyarrow (pip install "
                              "'aerodamage[sweep]'), or use a .csv file") from exc
        self.path = path
        self.columns = columns
        self.names = tuple(n for n, _ in columns)
        self.parts = path.with_name(path.name + ".parts")

    def _part_files(self) -> list[Path]:
        if not self.parts.is_dir():
            return []
        return sorted(self.parts.glob("part-*.parquet"))

    def finished_keys(self) -> set[str]:
        """Keys of the part files and of the consolidated file."""
        keys = {p.stem[len("part-"):] for p in self._part_files()}
        if self.path.is_file():
            import pyarrow.parquet as pq

            keys.update(pq.read_table(self.path, columns=["key"]).column("key").to_pylist())
        return keys

    def read(self) -> list[dict[str, Any]]:
        """The rows of the consolidated file, then of the parts (each key once)."""
        import pyarrow.parquet as pq

        rows: list[dict[str, Any]] = []
        if self.path.is_file():
            rows.extend(pq.read_table(self.path).to_pylist())
        for p in self._part_files():
            rows.extend(pq.read_table(p).to_pylist())
        seen: set[str] = set()
        out = []
        for r in rows:
            if r["key"] not in seen:
                seen.add(r["key"])
                out.append({n: r.get(n) for n in self.names})
        return out

    def write(self, row: Mapping[str, Any]) -> None:
        """Write the row as its own part file (atomically)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.parts.mkdir(parents=True, exist_ok=True)
        table = pa.Table.from_pylist([{n: row.get(n) for n in self.names}],
                                     schema=_arrow_schema(self.columns))
        final = self.parts / f"part-{row['key']}.parquet"
        tmp = self.parts / f".tmp-{row['key']}-{os.getpid()}"
        pq.write_table(table, tmp)
        os.replace(tmp, final)

    def close(self) -> None:
        """Nothing to close: every part file is complete."""

    def finish(self, order: Mapping[str, int]) -> None:
        """Consolidate the parts (and an earlier FILE.parquet) into FILE.parquet."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        rows = _ordered(self.read(), order)
        if rows:
            tmp = self.path.with_name(f".{self.path.name}.tmp{os.getpid()}")
            pq.write_table(pa.Table.from_pylist(rows, schema=_arrow_schema(self.columns)), tmp)
            os.replace(tmp, self.path)
        shutil.rmtree(self.parts, ignore_errors=True)


def open_sink(out: str | os.PathLike[str], columns: Columns = COLUMNS) -> Sink:
    """The sink of the output file ``out`` (:data:`SUFFIXES`: ``.csv`` or ``.parquet``) with
    the columns ``columns``; InvalidValueError for another suffix."""
    path = Path(out)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return CsvSink(path, columns)
    if suffix == ".parquet":
        return ParquetSink(path, columns)
    fail("out", "a file name ending in .csv or .parquet", str(out))


def read_results(out: str | os.PathLike[str], columns: Columns = COLUMNS
                 ) -> list[dict[str, Any]]:
    """The rows of a sweep output (CSV, or parquet with any parts not yet consolidated),
    typed as in ``columns`` (:data:`~.points.COLUMNS`; None for empty values)."""
    return open_sink(out, columns).read()
