"""Sensor, pose and truth CSV files (DESIGN.md §4).

Sensor CSV: scaled chip outputs in chip axes; each row carries IMU fields,
magnetometer fields, or both, the absent group left empty. Pose and truth CSV:
``t_s, q_nb (w x y z), p_n_m, v_n_m_s`` in the nav frame, then optional columns.
Malformed input raises ``RecordingError`` naming file and line; nothing is
skipped silently.
"""

from __future__ import annotations

import contextlib
import csv
import heapq
import io
import itertools
import math
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from sinsd.samples import ImuSample, MagSample, NavSolution

SENSOR_HEADER = (
    "t_s",
    "gyr_x_rad_s",
    "gyr_y_rad_s",
    "gyr_z_rad_s",
    "acc_x_m_s2",
    "acc_y_m_s2",
    "acc_z_m_s2",
    "mag_x_uT",
    "mag_y_uT",
    "mag_z_uT",
)
POSE_HEADER = (
    "t_s",
    "qw",
    "qx",
    "qy",
    "qz",
    "p_x_m",
    "p_y_m",
    "p_z_m",
    "v_x_m_s",
    "v_y_m_s",
    "v_z_m_s",
)
POSE_EXTRA = ("flags", "att_var_x_rad2", "att_var_y_rad2", "att_var_z_rad2")
"""Columns sinsd appends to the pose CSV after the fixed ones."""


class RecordingError(ValueError):
    """A malformed recording; the message starts with ``file:line:``."""


@dataclass(frozen=True, slots=True)
class SensorRow:
    """One sensor CSV row: IMU and/or magnetometer values in chip axes."""

    t_ns: int
    omega_s_rad_s: tuple[float, float, float] | None
    f_s_m_s2: tuple[float, float, float] | None
    mag_s_uT: tuple[float, float, float] | None


_DECIMAL = re.compile(r"^\s*(-?)(\d+)(?:\.(\d{0,9})\d*)?\s*$")


def _seconds_to_ns(text: str, t_s: float) -> int:
    """Exact ns from a plain decimal (what sinsd writes), else the float rounded."""
    whole, dot, frac = text.partition(".")
    if dot and len(frac) == 9 and text.isascii() and whole.isdigit() and frac.isdigit():
        # (sinsd's own nine decimals)
        return int(whole) * 1_000_000_000 + int(frac)
    m = _DECIMAL.match(text)
    if m is None:
        return round(t_s * 1e9)
    ns = int(m.group(2)) * 1_000_000_000 + int((m.group(3) or "").ljust(9, "0"))
    return -ns if m.group(1) else ns


MAX_T_NS = 2**63 - 1
"""The latest time a recording may hold: int64 nanoseconds, about 292 years."""


def _time_ns(where: str, text: str, t_s: float) -> int:
    """``t_s`` (finite, already parsed from ``text``) as ns, or a RecordingError.

    Times are CLOCK_MONOTONIC seconds, so never negative, and must fit int64 ns
    (what the navigator and the wire formats carry).
    """
    shown = text.strip()
    if t_s < 0.0:
        raise RecordingError(
            f"{where}: t_s = {shown} is negative; times are CLOCK_MONOTONIC seconds (>= 0)"
        )
    ns = _seconds_to_ns(text, t_s) if t_s < 1e10 else MAX_T_NS + 1  # round() of 1e308 overflows
    if ns > MAX_T_NS:
        raise RecordingError(
            f"{where}: t_s = {shown} is out of range; times must be at most "
            f"{format_t_s(MAX_T_NS)} s (int64 nanoseconds, 292 years)"
        )
    return ns


def format_t_s(t_ns: int) -> str:
    """Seconds with nine decimals, exact for any CLOCK_MONOTONIC value."""
    sign = "-" if t_ns < 0 else ""
    q, r = divmod(abs(t_ns), 1_000_000_000)
    return f"{sign}{q}.{r:09d}"


def _parse_group(
    fields: list[str], where: str, names: tuple[str, ...]
) -> tuple[float, float, float] | None:
    a, b, c = fields
    if a == b == c == "":
        return None
    try:
        x, y, z = float(a), float(b), float(c)
    except ValueError:
        pass  # (a blank or a word: named below)
    else:
        t = x + y + z
        if t - t == 0.0:  # all finite (an inf or a NaN makes it NaN)
            return x, y, z
    return _parse_group_checked(fields, where, names)


def _parse_group_checked(
    fields: list[str], where: str, names: tuple[str, ...]
) -> tuple[float, float, float] | None:
    """``_parse_group`` field by field, for the error that names the bad one."""
    empty = [f.strip() == "" for f in fields]
    if all(empty):
        return None
    if any(empty):
        missing = [n for n, e in zip(names, empty, strict=True) if e]
        raise RecordingError(f"{where}: incomplete group, missing {', '.join(missing)}")
    x, y, z = (_number(where, n, t) for n, t in zip(names, fields, strict=True))
    return x, y, z


def _number(where: str, name: str, text: str) -> float:
    """A finite float from one CSV field, or a RecordingError naming it."""
    try:
        v = float(text)
    except ValueError:
        raise RecordingError(f"{where}: {name} = {text!r} is not a number") from None
    if not math.isfinite(v):
        raise RecordingError(f"{where}: {name} = {text!r} is not finite")
    return v


def _open(path: Path) -> TextIO:
    # Undecodable bytes become lone surrogates, so that _text_lines can name their line
    # (a strict decoder fails a whole buffer ahead of the line csv is at).
    try:
        return path.open(newline="", encoding="utf-8-sig", errors="surrogateescape")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None


_UNDECODED = re.compile("[\udc80-\udcff]")
_BINARY_KINDS = (
    (b"\x1f\x8b", "it is gzip-compressed (gunzip it first)"),
    (b"PK\x03\x04", "it is a zip archive (extract the CSV first)"),
    (b"\xfd7zXZ", "it is xz-compressed (unxz it first)"),
    (b"BZh", "it is bzip2-compressed (bunzip2 it first)"),
    (b"\x89PNG", "it is a PNG image"),
)


def _text_lines(lines: Iterable[str], path: Path, what: str, first: int = 1) -> Iterator[str]:
    """``lines`` (line ``first`` onwards); a NUL or a byte that is not UTF-8 is a
    RecordingError naming its line (a binary file, a compressed recording, an image)."""
    for n, line in enumerate(lines, first):
        if "\0" not in line and (line.isascii() or not _UNDECODED.search(line)):
            yield line
            continue
        raw = line.encode("utf-8", "surrogateescape")
        kind = next((k for magic, k in _BINARY_KINDS if n == 1 and raw.startswith(magic)), None)
        if kind is None:
            bad = next(i for i, c in enumerate(line) if c == "\0" or _UNDECODED.match(c))
            kind = (
                f"NUL byte in column {bad + 1}"
                if line[bad] == "\0"
                else f"byte 0x{ord(line[bad]) - 0xDC00:02x} in column {bad + 1} is not UTF-8"
            )
        raise RecordingError(f"{path}:{n}: not a text file, expected a {what}: {kind}")


def _csv_records(
    lines: Iterable[str], path: Path, what: str, first: int = 1
) -> Iterator[tuple[int, list[str]]]:
    """(line number, fields) of each CSV record in ``lines`` (line ``first`` onwards)."""
    reader = csv.reader(_text_lines(lines, path, what, first))
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:  # e.g. a field beyond csv's size limit
            raise RecordingError(f"{path}:{first - 1 + reader.line_num}: {exc}") from None
        yield first - 1 + reader.line_num, row


def _csv_rows(path: Path, what: str) -> Iterator[tuple[int, list[str]]]:
    """(line number, fields) of each CSV record, header included."""
    with _open(path) as fh:
        yield from _csv_records(fh, path, what)


_BLOCK_LINES = 4096
"""Sensor CSV lines the bulk reader parses at once (about 0.4 MB of text)."""
_EXACT_T_S = 2.0e6
"""Below this (23 days), a time of at most nine decimals read as a float and rounded to
ns is exact (error < 0.25 ns); later times are converted from their text one by one."""
_LONG_FRACTION = re.compile(r"\n[^,\n]*\.\d{10}")
"""A time of ten or more decimals (after a newline): the exact reader truncates to ns."""
_EMPTY_GROUP = ",nan,nan,nan"
_NAN = float("nan")
_Block = tuple[list[int], list[list[float]]]
"""Times (ns) and rows of gyro, accelerometer and field values (NaN: an empty group)."""


def _bulk_block(lines: list[str], t_prev_ns: int) -> _Block | None:
    """Sensor rows (header excluded) parsed at once, if every row is what sinsd writes
    or another writer's plain decimals: each group whole or empty, every value finite,
    times >= 0 and not decreasing from ``t_prev_ns``. None for anything else, which
    the row-by-row reader then reads (and names the problem of, if there is one)."""
    text = "".join(lines)
    if "\r" in text:
        text = text.replace("\r\n", "\n")
    # Letters (nan, inf), quotes, NUL, stray CRs, non-ASCII: the row-by-row reader's.
    if (
        not text.isascii()
        or any(c in text for c in '"\0\rnN')
        or _LONG_FRACTION.search("\n" + text)
    ):
        return None
    if "\n\n" in "\n" + text:
        return None  # a blank line (loadtxt would skip it, with a warning)
    text = text.replace(",,,", _EMPTY_GROUP)  # (an empty group is three empty fields)
    if ",," in text or ",\n" in text or text.endswith(","):
        return None  # a group with one or two fields empty
    try:
        a = np.loadtxt(io.StringIO(text), delimiter=",", comments=None, ndmin=2)
    except ValueError:
        return None
    if a.shape != (len(lines), len(SENSOR_HEADER)):
        return None  # (loadtxt skips blank lines)
    t_s = a[:, 0]
    if not (t_s.min() >= 0.0 and t_s.max() < 1e9):
        return None
    if t_s.max() < _EXACT_T_S:
        t_ns = np.rint(t_s * 1e9).astype(np.int64)
    else:
        # (its float where the text is not a plain decimal, as the row-by-row reader)
        t_ns = np.array(
            [
                _seconds_to_ns(x[: x.index(",")], t)
                for x, t in zip(lines, t_s.tolist(), strict=True)
            ],
            np.int64,
        )
    if t_ns[0] < t_prev_ns or (t_ns[1:] < t_ns[:-1]).any():
        return None
    v = a[:, 1:]
    empty = np.isnan(v)
    gyr, acc, mag = empty[:, 0:3], empty[:, 3:6], empty[:, 6:9]
    imu_empty, mag_empty = gyr.any(axis=1), mag.any(axis=1)
    if (
        (imu_empty != gyr.all(axis=1)).any()
        or (imu_empty != acc.any(axis=1)).any()
        or (imu_empty != acc.all(axis=1)).any()
        or (mag_empty != mag.all(axis=1)).any()
        or (imu_empty & mag_empty).any()
        or np.isinf(v).any()  # (1e999)
    ):
        return None
    return t_ns.tolist(), v.tolist()


def _sensor_blocks(path: str | Path) -> Iterator[_Block]:
    """The rows of a sensor CSV, validated, in file order (time must not decrease), in
    blocks; bulk-parsed while rows look as sinsd writes them, row by row from the first
    block that does not (to the end: a quoted field may span lines).

    A file without a sample row is an error, raised after the header was read."""
    path = Path(path)
    with _open(path) as fh:
        first = fh.readline()
        _, header = next(_csv_records([first] if first else [], path, "sensor CSV"), (1, None))
        if header is None:
            raise RecordingError(f"{path}:1: empty file, expected the sensor CSV header")
        if tuple(h.strip() for h in header) != SENSOR_HEADER:
            raise RecordingError(
                f"{path}:1: not a sensor CSV header; expected exactly {','.join(SENSOR_HEADER)}"
            )
        t_prev_ns, line = -1, 2
        while True:
            lines = list(itertools.islice(fh, _BLOCK_LINES))
            if not lines:
                break
            block = _bulk_block(lines, t_prev_ns)
            if block is None:
                rest = _csv_records(itertools.chain(lines, fh), path, "sensor CSV", line)
                for row in _checked_rows(path, rest, t_prev_ns):
                    t_prev_ns = row.t_ns
                    yield [row.t_ns], [
                        [*(row.omega_s_rad_s or _NO_GROUP), *(row.f_s_m_s2 or _NO_GROUP),
                         *(row.mag_s_uT or _NO_GROUP)]
                    ]  # fmt: skip
                break
            t_prev_ns = block[0][-1]
            line += len(lines)
            yield block
        if t_prev_ns < 0:
            raise RecordingError(f"{path}: no samples: the file has the sensor CSV header only")


_NO_GROUP = (_NAN, _NAN, _NAN)


def _checked_rows(
    path: Path, rows: Iterator[tuple[int, list[str]]], t_prev_ns: int
) -> Iterator[SensorRow]:
    """Sensor rows checked one by one (time must not decrease from ``t_prev_ns``)."""
    t_prev: float | str = "-" if t_prev_ns < 0 else format_t_s(t_prev_ns)
    for line, row in rows:
        where = f"{path}:{line}"
        if not row:
            raise RecordingError(f"{where}: empty line")
        if len(row) != len(SENSOR_HEADER):
            raise RecordingError(f"{where}: {len(row)} fields, expected {len(SENSOR_HEADER)}")
        t_s = _number(where, "t_s", row[0])
        t_ns = _time_ns(where, row[0], t_s)
        if t_ns < t_prev_ns:
            raise RecordingError(f"{where}: t_s = {t_s} goes back in time (previous {t_prev})")
        t_prev, t_prev_ns = t_s, t_ns
        gyr = _parse_group(row[1:4], where, SENSOR_HEADER[1:4])
        acc = _parse_group(row[4:7], where, SENSOR_HEADER[4:7])
        mag = _parse_group(row[7:10], where, SENSOR_HEADER[7:10])
        if (gyr is None) != (acc is None):
            raise RecordingError(f"{where}: gyro and accelerometer fields must come together")
        if gyr is None and mag is None:
            raise RecordingError(f"{where}: row has neither IMU nor magnetometer values")
        yield SensorRow(t_ns, gyr, acc, mag)


def _group(r: list[float], i: int) -> tuple[float, float, float] | None:
    x = r[i]
    return None if x != x else (x, r[i + 1], r[i + 2])


def read_sensor_csv(path: str | Path) -> Iterator[SensorRow]:
    """Rows of a sensor CSV, validated, in file order (time must not decrease).

    A file without a sample row is an error, raised after the header was read."""
    for times, rows in _sensor_blocks(path):
        for t_ns, r in zip(times, rows, strict=True):
            yield SensorRow(t_ns, _group(r, 0), _group(r, 3), _group(r, 6))


def read_sensor_samples(path: str | Path) -> Iterator[ImuSample | MagSample]:
    """The samples of a sensor CSV in file order; a row with both groups gives its field
    sample first (it is applied at the IMU step of the same time)."""
    for times, rows in _sensor_blocks(path):
        for t_ns, r in zip(times, rows, strict=True):
            if r[6] == r[6]:  # (NaN: no field sample)
                yield MagSample(t_ns, (r[6], r[7], r[8]))
            if r[0] == r[0]:
                yield ImuSample(t_ns, (r[0], r[1], r[2]), (r[3], r[4], r[5]))


def _fmt(x: float) -> str:
    return format(x, ".10g")


class SensorCsvWriter:
    """Writes a sensor CSV row by row."""

    def __init__(self, fh: TextIO) -> None:
        self._fh = fh
        fh.write(",".join(SENSOR_HEADER) + "\n")

    def write(
        self,
        t_ns: int,
        omega_s_rad_s: object | None = None,
        f_s_m_s2: object | None = None,
        mag_s_uT: object | None = None,
    ) -> None:
        parts = [format_t_s(t_ns)]
        for group in (omega_s_rad_s, f_s_m_s2, mag_s_uT):
            parts.extend(("", "", "") if group is None else (_fmt(float(v)) for v in group))
        self._fh.write(",".join(parts) + "\n")


class SensorCsvSink:
    """A pipeline sink writing the sensor CSV in time order.

    Field samples arrive after IMU samples newer than them (stamped at the middle of
    their measurement), so rows are held for ``hold_ns`` behind the newest sample and
    written in time order; an IMU and a field sample of the same time share a row.
    ``close()`` writes what is held.
    """

    def __init__(self, fh: TextIO, hold_ns: int) -> None:
        self._writer = SensorCsvWriter(fh)
        self._hold_ns = hold_ns
        self._heap: list[tuple[int, int, ImuSample | MagSample]] = []
        self._n = 0
        self._row: list = []
        self.rows = 0
        self.first_t_ns: int | None = None
        self.last_t_ns: int | None = None

    def imu(self, s: ImuSample) -> None:
        self._push(s)

    def mag(self, s: MagSample) -> None:
        self._push(s)

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        pass

    def _push(self, s: ImuSample | MagSample) -> None:
        # The counter keeps equal times in arrival order (field before IMU in a row).
        self._n += 1
        heapq.heappush(self._heap, (s.t_ns, self._n, s))
        self._release(s.t_ns - self._hold_ns)

    def _release(self, before_ns: int | None) -> None:
        heap = self._heap
        while heap and (before_ns is None or heap[0][0] < before_ns):
            t_ns, _, s = heapq.heappop(heap)
            row = self._row
            if row and row[0] != t_ns:
                self._emit()
            if not self._row:
                self._row = row = [t_ns, None, None, None]
            if isinstance(s, ImuSample):
                if row[1] is not None:
                    self._emit()
                    self._row = row = [t_ns, None, None, None]
                row[1], row[2] = s.omega_s_rad_s, s.f_s_m_s2
            else:
                if row[3] is not None:
                    self._emit()
                    self._row = row = [t_ns, None, None, None]
                row[3] = s.mag_s_uT

    def _emit(self) -> None:
        r = self._row
        if self.first_t_ns is None:
            self.first_t_ns = r[0]
        self.last_t_ns = r[0]
        self._writer.write(r[0], r[1], r[2], r[3])
        self.rows += 1
        self._row = []

    def close(self) -> None:
        self._release(None)
        if self._row:
            self._emit()


def _floats(x: Sequence[float]) -> Sequence[float]:
    """An array's values as Python floats (they format faster than numpy scalars)."""
    return x.tolist() if isinstance(x, np.ndarray) else x


def _pose_fields(t_ns: int, q: object, p: object, v: object) -> str:
    """The leading columns shared by the pose and truth CSVs."""
    return (
        f"{format_t_s(t_ns)},{q[0]:.9f},{q[1]:.9f},{q[2]:.9f},{q[3]:.9f},"
        f"{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},{v[0]:.6f},{v[1]:.6f},{v[2]:.6f}"
    )


class PoseCsvWriter:
    """Writes one pose row per navigator solution."""

    def __init__(self, fh: TextIO) -> None:
        self._fh = fh
        fh.write(",".join(POSE_HEADER + POSE_EXTRA) + "\n")

    def write(self, sol: NavSolution) -> None:
        a = _floats(sol.att_var_rad2)
        head = _pose_fields(sol.t_ns, _floats(sol.q_nb), _floats(sol.p_n_m), _floats(sol.v_n_m_s))
        self._fh.write(f"{head},{int(sol.flags)},{a[0]:.6g},{a[1]:.6g},{a[2]:.6g}\n")


class TruthCsvWriter:
    """Writes the truth CSV: the pose CSV's leading columns only."""

    def __init__(self, fh: TextIO) -> None:
        self._fh = fh
        fh.write(",".join(POSE_HEADER) + "\n")

    def write_rows(
        self, t_ns: Sequence[int], q_nb: np.ndarray, p_n_m: np.ndarray, v_n_m_s: np.ndarray
    ) -> None:
        """One row per time, with the (N, 4), (N, 3), (N, 3) truth at those times."""
        self._fh.writelines(
            _pose_fields(t, q_nb[i], p_n_m[i], v_n_m_s[i]) + "\n" for i, t in enumerate(t_ns)
        )


@dataclass(frozen=True, slots=True)
class PoseTable:
    """A pose or truth CSV as arrays: t_s (N,), q_nb (N,4), p_n_m (N,3), v_n_m_s (N,3)."""

    t_s: np.ndarray
    q_nb: np.ndarray
    p_n_m: np.ndarray
    v_n_m_s: np.ndarray
    extra: dict[str, np.ndarray]


def read_pose_csv(path: str | Path) -> PoseTable:
    """A pose or truth CSV (both share the leading columns)."""
    path = Path(path)
    with contextlib.closing(_csv_rows(path, "pose CSV")) as records:
        _, header = next(records, (1, None))
        if header is None or tuple(h.strip() for h in header[: len(POSE_HEADER)]) != POSE_HEADER:
            raise RecordingError(
                f"{path}:1: not a pose CSV header; expected it to start with "
                f"{','.join(POSE_HEADER)}"
            )
        rows = []
        for line, row in records:
            where = f"{path}:{line}"
            if len(row) != len(header):
                raise RecordingError(f"{where}: {len(row)} fields, expected {len(header)}")
            values = [_number(where, n, t) for n, t in zip(header, row, strict=True)]
            _time_ns(where, row[0], values[0])
            if rows and values[0] < rows[-1][0]:
                raise RecordingError(f"{where}: t_s = {values[0]} goes back in time")
            rows.append(values)
    a = np.array(rows, dtype=float).reshape(-1, len(header))
    extra = {name: a[:, i] for i, name in enumerate(header) if i >= len(POSE_HEADER)}
    return PoseTable(a[:, 0], a[:, 1:5], a[:, 5:8], a[:, 8:11], extra)
