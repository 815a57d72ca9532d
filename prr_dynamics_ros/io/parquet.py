"""
Per-sample Parquet tables of an offline run: one row per kept sample, streamed.

Columns (in this order): ``time`` (header stamp, s, float64), ``stamp_ns``
(the same stamp, ns, int64, exact), then per joint in model order
``q.<joint>``, ``qd.<joint>``, ``qdd.<joint>`` and ``<term>.<joint>`` for
every published term (float64).  Each field's metadata has its ``unit``
(and a term's ``description``); the schema metadata holds the same units as
JSON under ``units`` plus ``joint_names``, ``joint_types`` and ``terms``.

The file is written through pyarrow's ParquetWriter, one row group per
:meth:`ParquetSampleWriter.write`, so memory stays bounded whatever the
bag.  A Parquet file is readable only once its footer is written, and only
:meth:`~ParquetSampleWriter.close` writes it: a run that fails or is killed
leaves a file every reader rejects (no footer), never a shorter table that
looks whole.  Where the file is written atomically is the caller's concern.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import BinaryIO, Sequence

import numpy as np

from ..schema import force_unit, MOTION_UNITS, TERMS

#: The motion quantities, in column order, and their place in MOTION_UNITS.
MOTION = ('q', 'qd', 'qdd')
_DESCRIPTIONS = {term.name: term.description for term in TERMS}


def columns(joint_names: Sequence[str], terms: Sequence[str], joint_types: Sequence[str]
            ) -> list[tuple[str, str]]:
    """Return (column name, unit) of every column, in file order."""
    motion = [(f'{quantity}.{name}', MOTION_UNITS[kind][k])
              for k, quantity in enumerate(MOTION) for name, kind in zip(joint_names, joint_types)]
    forces = [(f'{term}.{name}', force_unit(kind))
              for term in terms for name, kind in zip(joint_names, joint_types)]
    return [('time', 's'), ('stamp_ns', 'ns'), *motion, *forces]


def parquet_schema(joint_names: Sequence[str], terms: Sequence[str],
                   joint_types: Sequence[str]):
    """Return the pyarrow schema of the table (see the module docstring)."""
    import pyarrow as pa

    fields = []
    for name, unit in columns(joint_names, terms, joint_types):
        metadata = {'unit': unit}
        term = name.partition('.')[0]
        if term in _DESCRIPTIONS:
            metadata['description'] = _DESCRIPTIONS[term]
        fields.append(pa.field(name, pa.int64() if name == 'stamp_ns' else pa.float64(),
                               nullable=False, metadata=metadata))
    units = dict(columns(joint_names, terms, joint_types))
    return pa.schema(fields, metadata={
        'units': json.dumps(units, ensure_ascii=False),
        'joint_names': json.dumps(list(joint_names)),
        'joint_types': json.dumps(list(joint_types)),
        'terms': json.dumps(list(terms))})


class _Cuttable:
    """A caller's binary stream that takes no more writes once cut (it stays open)."""

    def __init__(self, stream: BinaryIO) -> None:
        self._stream = stream
        self.closed = False

    def write(self, data: bytes) -> int:
        if self.closed:
            raise ValueError('the Parquet output was aborted')
        return self._stream.write(data)

    def flush(self) -> None:
        self._stream.flush()

    def tell(self) -> int:
        return self._stream.tell()

    def close(self) -> None:
        self.closed = True


class ParquetSampleWriter:
    """
    Write a run's samples to one Parquet file, one row group per :meth:`write`.

    ``where`` is a path (created or truncated, written in place) or a binary
    stream (left open).  ``joint_types`` ('revolute', 'prismatic') give the
    units.  Use as a context manager, or call :meth:`close` when done:
    without it (an exception, :meth:`abort`, or the object simply dropped)
    the file gets no footer and is not a readable Parquet file.
    """

    def __init__(self, where: str | os.PathLike | BinaryIO, joint_names: Sequence[str],
                 terms: Sequence[str], joint_types: Sequence[str], *,
                 compression: str = 'zstd') -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self._pa = pa
        self.terms = list(terms)
        self.schema = parquet_schema(joint_names, terms, joint_types)
        if isinstance(where, (str, os.PathLike)):
            self._sink = pa.OSFile(str(Path(where)), 'wb')
        else:
            self._sink = pa.PythonFile(_Cuttable(where), mode='w')
        self._writer = pq.ParquetWriter(self._sink, self.schema, compression=compression)
        self.rows = 0

    def write(self, sec: np.ndarray, nanosec: np.ndarray, q: np.ndarray, qd: np.ndarray,
              qdd: np.ndarray, dynamics: object) -> None:
        """Add K samples: stamps (K,), q, q̇, q̈ (K, n), and ``dynamics.<term>`` (K, n)."""
        if not len(sec):
            return
        stamp = np.asarray(sec, np.int64) * 10**9 + np.asarray(nanosec, np.int64)
        time = np.asarray(sec, np.float64) + np.asarray(nanosec, np.float64) * 1e-9
        blocks = [q, qd, qdd, *(getattr(dynamics, term) for term in self.terms)]
        values = [np.ascontiguousarray(block[:, j], np.float64)
                  for block in blocks for j in range(block.shape[1])]
        table = self._pa.Table.from_arrays(
            [self._array(time), self._array(stamp), *map(self._array, values)],
            schema=self.schema)
        self._writer.write_table(table, row_group_size=len(table))
        self.rows += len(table)

    def _array(self, values: np.ndarray) -> object:
        """
        Return a contiguous float64 or int64 array as a pyarrow array, sharing its memory.

        What ``pa.array`` gives, but its first call imports pandas (half a
        second) to see whether ``values`` is a pandas object.
        """
        pa = self._pa
        kind = pa.int64() if values.dtype == np.int64 else pa.float64()
        values = np.ascontiguousarray(values, kind.to_pandas_dtype())
        return pa.Array.from_buffers(kind, len(values), [None, pa.py_buffer(values)])

    def close(self) -> None:
        """Write the footer: the file is complete and readable from now on."""
        if self._writer.is_open:
            self._writer.close()
            self._sink.close()

    def abort(self) -> None:
        """Stop without a footer, so that no reader takes the file for a whole table."""
        if self._writer.is_open:
            self._sink.close()
            # pyarrow would otherwise write the footer when the writer is garbage collected.
            self._writer.is_open = False

    def __enter__(self) -> ParquetSampleWriter:
        return self

    def __exit__(self, kind: object, *rest: object) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()

    def __del__(self) -> None:
        if getattr(self, '_writer', None) is not None:
            self.abort()
