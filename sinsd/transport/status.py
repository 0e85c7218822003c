"""The daemon's health: one typed, versioned tree, published as JSON and decoded by clients.

The daemon fills a :class:`Status` once per ``daemon.status_period_s``; rates and ratios
are over that period, counters since start. ``Status.from_json`` reads any version at
least 1: unknown keys are ignored and missing ones keep their defaults, so layouts only
grow.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field
from typing import Any

__all__ = ["STATUS_VERSION", "Status"]

from sinsd.transport.wire import STATUS_VERSION


@dataclass(slots=True)
class Rates:
    """Per second over the last status period; nominal: what the chips were set to."""

    imu: float = 0.0
    mag: float = 0.0
    pose: float = 0.0
    imu_nominal: float = 0.0
    mag_nominal: float | None = None


@dataclass(slots=True)
class ImuHealth:
    """ADIS16470 counters since start (driver and pipeline)."""

    samples: int = 0
    missed: int = 0
    """Samples the chip produced that were never read (DATA_CNTR gaps)."""
    corrupt: int = 0
    """Bursts dropped for a bad checksum or an all-zero payload."""
    stale: int = 0
    bus_errors: int = 0
    lost_edges: int = 0
    unmatched_edges: int = 0
    skipped_edges: int = 0
    """Data-ready edges queued before a burst beyond its DATA_CNTR step, passed over (a
    glitch on the line, edges delivered late together; lost ones are in ``lost_edges``)."""
    diag_errors: int = 0
    counter_restarts: int = 0
    spurious_wakeups: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    time_gaps: int = 0
    longest_gap_s: float = 0.0
    failures: int = 0
    """Reads the driver gave up on: the chip was taken out and re-probed."""
    restarts: int = 0
    off: str = ""
    """Why the IMU is out of service now ("" while it is read)."""
    loop_stalls: int = 0
    """Times the sampling loop fell behind the data-ready edges (samples missed)."""
    longest_stall_s: float = 0.0


@dataclass(slots=True)
class MagHealth:
    """RM3100 counters since start (driver and pipeline)."""

    mode: str = "polled"
    """``polled`` (STATUS over SPI) or ``drdy`` (its DRDY pin)."""
    samples: int = 0
    polls: int = 0
    early_windows: int = 0
    bus_errors: int = 0
    lost_edges: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    t_sigma_us_mean: float | None = None
    t_sigma_us_max: float = 0.0
    failures: int = 0
    restarts: int = 0
    off: str = ""
    """Why the magnetometer is off now ("" while it is read)."""
    out_of_range: int = 0
    """Readings beyond the chip's ±800 µT range (saturated), not used."""


@dataclass(slots=True)
class Window:
    """Rates and counts over the last ``span_s`` seconds (a sliding window)."""

    span_s: float = 0.0
    imu_hz: float = 0.0
    mag_hz: float = 0.0
    pose_hz: float = 0.0
    imu_missed: int = 0
    imu_corrupt: int = 0
    imu_bus_errors: int = 0
    imu_failures: int = 0
    mag_bus_errors: int = 0
    mag_failures: int = 0
    mag_out_of_range: int = 0
    time_gaps: int = 0
    loop_stalls: int = 0
    acc_rejected: float | None = None
    mag_rejected: float | None = None


@dataclass(slots=True)
class Latency:
    """Percentiles over the last status period, µs."""

    p50: float | None = None
    p99: float | None = None
    max: float | None = None
    n: int = 0


@dataclass(slots=True)
class Gating:
    """Fractions over the last status period (None: nothing to divide by)."""

    acc_rejected: float | None = None
    mag_applied: float | None = None
    mag_rejected: float | None = None
    mag_stale: float | None = None


@dataclass(slots=True)
class Published:
    pose: int = 0
    imu: int = 0
    mag: int = 0
    pose_decimation: int = 1


@dataclass(slots=True)
class Calibration:
    source: str = ""
    hard_iron_uT: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    soft_iron: list[list[float]] = field(
        default_factory=lambda: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    )


@dataclass(slots=True)
class Recording:
    """The daemon's own recording (``[record]``)."""

    file: str = ""
    """The file being written."""
    files: int = 0
    """Files written since the start (rotation)."""
    bytes: int = 0
    """Size of the current file."""
    failed: str = ""
    """Why the recording stopped, or empty while it runs."""


@dataclass(slots=True)
class Sched:
    policy: str = "other"
    priority: int = 0
    affinity: list[int] = field(default_factory=list)


@dataclass(slots=True)
class Status:
    """Everything ``<prefix>/status`` says."""

    version: int = STATUS_VERSION
    t_ns: int = 0
    """CLOCK_MONOTONIC of the report."""
    wall_ns: int = 0
    uptime_s: float = 0.0
    state: str = "starting"
    """``starting`` (no IMU sample yet), ``aligning`` (keep the robot still), ``running``,
    or ``degraded`` (running, with ``reasons``)."""
    reasons: list[str] = field(default_factory=list)
    """What is wrong now, worst first (empty while all is well)."""
    aligned: bool = False
    flags: int = 0
    """NavFlags of the newest pose."""
    frame: str = "enu"
    prefix: str = ""
    sensors: str = ""
    rates_hz: Rates = field(default_factory=Rates)
    missed_samples: int = 0
    window_1s: Window = field(default_factory=Window)
    window_10s: Window = field(default_factory=Window)
    imu: ImuHealth = field(default_factory=ImuHealth)
    mag: MagHealth | None = None
    navigator: dict[str, int] = field(default_factory=dict)
    """The navigator's counters (``NavCounters``; with the error-state filter also its
    own, prefixed ``eskf_``: rests refused and forced, field disturbed and re-learned)."""
    gating: Gating = field(default_factory=Gating)
    latency_us: Latency = field(default_factory=Latency)
    """Data-ready edge to publication."""
    processing_us: Latency = field(default_factory=Latency)
    """Wake-up on the edge to publication."""
    published: Published = field(default_factory=Published)
    calibration: Calibration = field(default_factory=Calibration)
    recording: Recording | None = None
    """None when ``[record] path`` is not set."""
    sched: Sched = field(default_factory=Sched)
    threads: dict[str, int] = field(default_factory=dict)
    """Native thread ids by role (for ``top -H``)."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> bytes:
        return json.dumps(self.to_dict(), separators=(",", ":")).encode()

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> Status:
        """A status document of any version ≥ 1 (ValueError if it is not one)."""
        if not isinstance(doc, dict) or not isinstance(doc.get("version"), int):
            raise ValueError("not a sinsd status document (no version)")
        if doc["version"] < 1:
            raise ValueError(f"status version {doc['version']} is not supported")
        return _from(cls, doc)

    @classmethod
    def from_json(cls, payload: bytes | bytearray | memoryview | str) -> Status:
        text = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
        return cls.from_dict(json.loads(text))


_HINTS: dict[type, dict[str, Any]] = {}


def _from(cls: type, doc: dict[str, Any]) -> Any:
    hints = _HINTS.get(cls) or _HINTS.setdefault(cls, typing.get_type_hints(cls))
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in doc:
            continue
        v = doc[f.name]
        typ = hints[f.name]
        inner = [a for a in typing.get_args(typ) if dataclasses.is_dataclass(a)]
        sub = typ if dataclasses.is_dataclass(typ) else (inner[0] if inner else None)
        if sub is not None and isinstance(v, dict):
            v = _from(sub, v)
        kwargs[f.name] = v
    return cls(**kwargs)
