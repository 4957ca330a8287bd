"""metrics.csv in memory linear in its rows with a small constant: column arrays, and a light view per row.

A row of ``csv.DictReader`` holds a dict and one str per cell (about 3 KB a row of 30 columns: 3 GB for a
million episodes). ``Table`` keeps a numeric column as float64 values (the cell's text is their ``repr``,
or ``str(int(...))`` for integer columns; a cell that is neither is kept as text apart) and a text column
as codes into its distinct values (agent, env, spec, flags repeat row after row). ``Row`` is a read-only
mapping over one row: every cell reads back as the exact text of the file, but the columns read as bools
(``read(path, bools=...)``: "True" / "False" cells, such as ``failed``).
"""

from __future__ import annotations

import csv
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

CHUNK = 8192  # rows parsed at a time
_REPR, _INT = np.uint8(0), np.uint8(1)  # how a numeric cell's text is spelled


class _Numeric:
    """A column of numbers: values, how each is spelled, and the cells that are not numbers (text apart)."""

    def __init__(self) -> None:
        self.values: list[np.ndarray] = []
        self.spelling: list[np.ndarray] = []
        self.other: dict[int, str] = {}
        self.size = 0

    def extend(self, cells: tuple[str, ...]) -> bool:
        """Append cells; False (nothing appended) when too many of them are not numbers."""
        vals = np.empty(len(cells))
        spell = np.zeros(len(cells), np.uint8)
        other: dict[int, str] = {}
        for k, c in enumerate(cells):
            try:
                v = float(c)
            except ValueError:
                other[self.size + k], vals[k] = c, np.nan
                continue
            vals[k] = v
            if repr(v) != c:
                if v.is_integer() and str(int(v)) == c:
                    spell[k] = _INT
                else:
                    other[self.size + k] = c
        if len(self.other) + len(other) > max(64, (self.size + len(cells)) // 16):
            return False
        self.values.append(vals)
        self.spelling.append(spell)
        self.other.update(other)
        self.size += len(cells)
        return True

    def freeze(self) -> None:
        self.values = [np.concatenate(self.values)] if self.values else [np.empty(0)]
        self.spelling = [np.concatenate(self.spelling)] if self.spelling else [np.empty(0, np.uint8)]

    def cell(self, i: int) -> str:
        if i in self.other:
            return self.other[i]
        v = float(self.values[0][i])
        return str(int(v)) if self.spelling[0][i] == _INT else repr(v)

    def texts(self) -> list[str]:
        """Every cell's text (while the column is built: to turn it into a text column)."""
        self.freeze()
        return [self.cell(i) for i in range(self.size)]


class _Text:
    """A column of text: codes into its distinct values."""

    def __init__(self, cells: list[str] | tuple[str, ...] = ()) -> None:
        self.distinct: list[str] = []
        self.index: dict[str, int] = {}
        self.codes: list[np.ndarray] = []
        self.extend(cells)

    def extend(self, cells: list[str] | tuple[str, ...]) -> bool:
        codes = np.empty(len(cells), np.int32)
        for k, c in enumerate(cells):
            code = self.index.get(c)
            if code is None:
                code = self.index[c] = len(self.distinct)
                self.distinct.append(c)
            codes[k] = code
        self.codes.append(codes)
        return True

    def freeze(self) -> None:
        self.codes = [np.concatenate(self.codes)] if self.codes else [np.empty(0, np.int32)]
        self.index = {}

    def cell(self, i: int) -> str:
        return self.distinct[int(self.codes[0][i])]


class Table:
    """The cells of a CSV file with a header, by column (``read``)."""

    def __init__(
        self, fieldnames: list[str], columns: list[_Numeric | _Text], size: int, bools: frozenset[str] = frozenset()
    ) -> None:
        self.fieldnames = fieldnames
        self.bools = bools
        self._position = {name: j for j, name in enumerate(fieldnames)}
        self._columns = columns
        self.size = size

    @classmethod
    def read(cls, path: Path, bools: tuple[str, ...] = ()) -> Table:
        """Parse ``path`` (a header line, then rows of as many cells) ``CHUNK`` rows at a time; the columns
        ``bools`` (those of them the file has) read as bools.

        Raises:
            ValueError: a row has another number of cells than the header, or a cell of a ``bools`` column is
                neither "True" nor "False" (naming its line).
        """
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            fieldnames = next(reader, [])
            columns: list[_Numeric | _Text] = [_Numeric() for _ in fieldnames]
            size = 0
            while True:
                chunk = [r for _, r in zip(range(CHUNK), reader, strict=False)]
                if not chunk:
                    break
                for k, r in enumerate(chunk):
                    if len(r) != len(fieldnames):
                        raise ValueError(
                            f"{path} line {reader.line_num - len(chunk) + k + 1} has {len(r)} cells, "
                            f"the header {len(fieldnames)}"
                        )
                for j, cells in enumerate(zip(*chunk, strict=True)):
                    column = columns[j]
                    if isinstance(column, _Numeric) and not column.extend(cells):  # too many texts: a text column
                        columns[j] = _Text(column.texts() + list(cells))
                    elif isinstance(column, _Text):
                        column.extend(cells)
                size += len(chunk)
        for c in columns:
            c.freeze()
        table = cls(fieldnames, columns, size, frozenset(b for b in bools if b in fieldnames))
        for name in table.bools:
            column = columns[table._position[name]]
            if isinstance(column, _Text) and set(column.distinct) <= {"True", "False"}:
                continue
            bad = next((i for i in range(size) if table.cell(i, name) not in ("True", "False")), None)
            if bad is not None:
                raise ValueError(
                    f"{path} line {bad + 2}: the {name} cell must be 'True' or 'False', got {table.cell(bad, name)!r}"
                )
        return table

    def cell(self, i: int, name: str) -> str:
        """The text of row ``i``'s cell in column ``name`` (KeyError for a column the file does not have)."""
        return self._columns[self._position[name]].cell(i)

    def value(self, i: int, name: str) -> str | bool:
        """Row ``i``'s cell in column ``name``: its text, or a bool in a ``bools`` column."""
        text = self.cell(i, name)
        return text == "True" if name in self.bools else text

    def has(self, name: str) -> bool:
        return name in self._position

    def rename(self, fieldnames: Sequence[str]) -> None:
        """Give the columns new names, in order (as many as the header has)."""
        if len(fieldnames) != len(self.fieldnames):
            raise ValueError(f"rename needs {len(self.fieldnames)} column names, got {len(fieldnames)}")
        self.fieldnames = list(fieldnames)
        self._position = {name: j for j, name in enumerate(self.fieldnames)}

    def rows(self) -> list[Row]:
        return [Row(self, i) for i in range(self.size)]


class Row(Mapping[str, Any]):
    """One row of a ``Table``, read-only, as ``{column: cell text}`` (a bool in the table's ``bools`` columns)."""

    __slots__ = ("_i", "_table")

    def __init__(self, table: Table, i: int) -> None:
        self._table = table
        self._i = i

    def __getitem__(self, name: str) -> Any:
        if not self._table.has(name):
            raise KeyError(name)
        return self._table.value(self._i, name)

    def __iter__(self) -> Iterator[str]:
        return iter(self._table.fieldnames)

    def __len__(self) -> int:
        return len(self._table.fieldnames)

    def __repr__(self) -> str:
        return f"Row({dict(self)!r})"
