"""Delimited text tables read column by column, without a Python loop over the records.

A table is bytes: records end at b"\\n" (a b"\\r" before it is dropped), fields are separated by one separator byte
(tab for MGD77T, comma for CSV). `split_table` finds every record and separator once with numpy; a column is then
gathered into a fixed-width byte matrix (NUL-padded, so numpy's bytes dtype strips the padding) and converted by
numpy in one call per chunk. A field that is not a number gives one InputError naming the file, the line and the
column. Empty lines and lines starting with `comment` are not records (they keep their line numbers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rapins_grav.errors import InputError

CHUNK = 1 << 18            # records converted per numpy call (bounds the byte matrix to a few MB)
MAX_NUMBER_CHARS = 40      # a numeric field longer than this is text
_NUMERIC = np.zeros(256, dtype=bool)
for _c in b"0123456789+-.eE naNA\t":
    _NUMERIC[_c] = True
_NUMERIC[0] = True         # the padding


@dataclass(frozen=True)
class Table:
    """The records of a delimited text: byte offsets into `buf` (uint8) and 1-based line numbers.

    delims: sorted byte offsets of every separator and record end (a newline, or the end of the data); field k of a
    record runs from just after its k-th delimiter (or its start, for k = 0) to its (k+1)-th. start: the first byte
    of each record; first: index into `delims` of its first delimiter; n_sep: its separators (fields - 1); line:
    its line number in the file."""

    source: str
    buf: np.ndarray
    delims: np.ndarray
    start: np.ndarray
    first: np.ndarray
    n_sep: np.ndarray
    line: np.ndarray

    @property
    def n_records(self) -> int:
        """The number of records (lines with data) in the table."""
        return int(self.start.size)

    @property
    def stop(self) -> np.ndarray:
        """One past the last byte of each record."""
        return self.delims[self.first + self.n_sep]

    def subset(self, keep: np.ndarray) -> "Table":
        """The records where `keep` is true (e.g. without the header)."""
        return Table(self.source, self.buf, self.delims, self.start[keep], self.first[keep], self.n_sep[keep],
                     self.line[keep])


def split_table(data: bytes, sep: bytes, source: str, *, comment: bytes | None = None) -> Table:
    """Locate the records and separators of `data` (see the module docstring). `sep` is one byte."""
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n")
    buf = np.frombuffer(data, dtype=np.uint8)
    s = ord(sep)
    if s == 9:   # tab and newline are the bytes 9 and 10: (byte - 9) mod 256 < 2 finds both in one pass
        pos = np.flatnonzero((buf - np.uint8(9)) < 2)
    else:
        pos = np.flatnonzero((buf == s) | (buf == 10))
    is_nl = buf[pos] == 10
    if not data.endswith(b"\n"):   # the last record ends at the end of the data
        pos = np.concatenate([pos, [buf.size]])
        is_nl = np.concatenate([is_nl, [True]])
    ends = np.flatnonzero(is_nl)                  # index in pos of each record's end
    first = np.concatenate([[0], ends[:-1] + 1])
    n_sep = ends - first
    start = np.concatenate([[0], pos[ends[:-1]] + 1])
    line = np.arange(1, ends.size + 1)
    keep = pos[ends] > start
    if comment is not None:
        keep &= buf[np.minimum(start, max(buf.size - 1, 0))] != ord(comment)
    return Table(source, buf, pos, start[keep], first[keep], n_sep[keep], line[keep])


def field_bounds(t: Table, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Byte range [start, stop) of field k (0-based) of every record; an absent field is empty (at the end)."""
    has = t.n_sep >= k
    end = t.first + t.n_sep
    hi = t.delims[np.where(has, t.first + k, end)]
    lo = t.start if k == 0 else np.where(has, t.delims[np.minimum(t.first + k - 1, end)] + 1, hi)
    return lo, hi


def field_text(t: Table, k: int, i: int) -> str:
    """Field k of record i as text (stripped)."""
    lo, hi = field_bounds(t.subset(np.arange(t.n_records) == i), k)
    return t.buf[lo[0]:hi[0]].tobytes().decode("utf-8", "replace").strip()


def field_matrix(t: Table, lo: np.ndarray, hi: np.ndarray, width: int) -> np.ndarray:
    """The bytes of the fields [lo, hi) as an (n, width) uint8 matrix, NUL-padded (fields must fit)."""
    idx = lo[:, None] + np.arange(width)
    inside = idx < hi[:, None]
    return np.where(inside, t.buf[np.minimum(idx, t.buf.size - 1)], 0).astype(np.uint8)


def _text_error(t: Table, i: int, lo, hi, name: str) -> InputError:
    raw = t.buf[lo[i]:hi[i]].tobytes().decode("utf-8", "replace")
    return InputError(f"line {t.line[i]}: column {name}: {raw!r} is not a number.", file=t.source)


def numeric_column(t: Table, k: int, name: str) -> np.ndarray:
    """Field k of every record as float64; an empty (or blank) field is NaN. Text is an InputError naming the line."""
    lo, hi = field_bounds(t, k)
    out = np.empty(t.n_records)
    for a in range(0, t.n_records, CHUNK):
        b = min(a + CHUNK, t.n_records)
        out[a:b] = _convert(t, lo, hi, a, b, name)
    return out


def _convert(t: Table, lo, hi, a: int, b: int, name: str) -> np.ndarray:
    length = hi[a:b] - lo[a:b]
    if length.size == 0:
        return np.empty(0)
    if length.max() > MAX_NUMBER_CHARS:
        raise _text_error(t, a + int(np.argmax(length > MAX_NUMBER_CHARS)), lo, hi, name)
    width = max(int(length.max()), 3)
    if not length.any():
        return np.full(b - a, np.nan)   # an empty column (e.g. an unused quality code)
    m = field_matrix(t, lo[a:b], hi[a:b], width)
    bad = ~_NUMERIC[m].all(axis=1)
    if bad.any():
        raise _text_error(t, a + int(np.argmax(bad)), lo, hi, name)
    blank = ((m == 0) | (m == 32) | (m == 9)).all(axis=1)
    m[blank, :3] = np.frombuffer(b"nan", dtype=np.uint8)
    m[blank, 3:] = 0
    s = np.ascontiguousarray(m).view(f"S{width}").ravel()
    try:
        return s.astype(np.float64)
    except ValueError:
        for j, v in enumerate(s):
            try:
                float(v)
            except ValueError:
                raise _text_error(t, a + j, lo, hi, name) from None
        raise
