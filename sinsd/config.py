"""sinsd.toml → a validated tree of frozen dataclasses.

Every parameter is declared once, on its dataclass, with :func:`sinsd.params.param`
(unit, bounds, meaning): the navigator's in ``nav/``, the daemon's here
(``HardwareConfig``, ``ZenohConfig``, ``DaemonConfig``, ``SimConfig``). ``SECTIONS``
says which dataclass fields make up each TOML section; a key is its field's name
(behind a section prefix for nested parts), an angle's key says ``_deg`` where the
field says ``_rad`` and is given in degrees. The schema, the validation messages and the
documented example ``systemd/sinsd.toml`` (:func:`example_toml`) all come from those
declarations. Unknown keys, wrong types and out-of-range values are ``ConfigError``s
naming the file and key path (``attitude.obs_tilt_sigma_deg``).

:func:`load` returns a :class:`Config`: ``navigation`` (the navigator's parameters,
calibration applied), ``hardware``, ``zenoh``, ``daemon``, ``sim``, radians inside.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import re
import sys
import textwrap
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np

from sinsd.conventions import DEFAULT_ENDPOINT
from sinsd.nav.attitude_ekf import ArticleEkfParams
from sinsd.nav.dead_reckoning import DR_PROFILES, PROFILE_KEYS, DeadReckoningParams
from sinsd.nav.drift import DriftParams
from sinsd.nav.eskf import VEHICLE_KEYS, VEHICLE_KINDS, EskfParams
from sinsd.nav.gating import GatingParams
from sinsd.nav.magcal import MagCalibration
from sinsd.nav.mounting import MountingError
from sinsd.nav.navigator import NavigatorParams
from sinsd.nav.stationary import StationaryParams
from sinsd.nav.strapdown import UncertaintyParams
from sinsd.nav.wahba import WahbaParams
from sinsd.nav.zupt import RulesParams
from sinsd.params import ParamError, ParamSpec, check, param, specs, validate

SIM_SCENARIOS = ("static", "chair", "tumble", "handheld")
"""As ``sinsd.sim.trajectory.SCENARIOS`` (checked by a test; config does not import sim)."""

_DEG = math.pi / 180.0


class ConfigError(ValueError):
    """A configuration problem; the message names the file and key path."""


# -- the daemon's own parameters ------------------------------------------------------------


class SpiDevice(NamedTuple):
    """A spidev node ``/dev/spidev<bus>.<cs>``, parsed once at load."""

    bus: int
    cs: int

    @property
    def path(self) -> str:
        return f"/dev/spidev{self.bus}.{self.cs}"

    @classmethod
    def parse(cls, value: object) -> SpiDevice:
        m = re.fullmatch(r"/dev/spidev(\d+)\.(\d+)", value) if isinstance(value, str) else None
        if m is None:
            raise ValueError(f"expected /dev/spidev<bus>.<cs>, got {value!r}")
        return cls(int(m.group(1)), int(m.group(2)))


def _spidev(default: str, doc: str) -> Any:
    return param(SpiDevice.parse(default), parse=SpiDevice.parse, show=lambda d: d.path, doc=doc)


@dataclass(frozen=True, slots=True)
class HardwareConfig:
    """``[hardware]``: the SPI devices, data-ready lines and chip settings."""

    imu_spi_device: SpiDevice = _spidev("/dev/spidev0.0", "ADIS16470 spidev node")
    imu_spi_speed_hz: int = param(
        1_000_000, unit="Hz", ge=100_000, le=2_000_000, doc="ADIS16470 SCLK (bursts at ≤ 1 MHz)"
    )
    imu_drdy_chip: str = param("/dev/gpiochip0", doc="GPIO chip of the ADIS16470 DR line")
    imu_drdy_line: int = param(24, ge=0, le=1023, doc="line offset of the ADIS16470 DR pin")
    imu_rate_hz: float = param(
        200.0, unit="Hz", ge=1.0, le=2000.0, doc="IMU output rate: 2000/(DEC_RATE+1), nearest"
    )
    imu_filter_size: int = param(
        0, ge=0, le=6, doc="ADIS16470 Bartlett filter B (FILT_CTRL): 2 × 2**B taps"
    )
    mag_enabled: bool = param(True, doc="read the RM3100 (false: IMU only)")
    mag_spi_device: SpiDevice = _spidev("/dev/spidev0.1", "RM3100 spidev node")
    mag_spi_speed_hz: int = param(1_000_000, unit="Hz", ge=10_000, le=1_000_000, doc="RM3100 SCLK")
    mag_drdy_chip: str = param("/dev/gpiochip0", doc="GPIO chip of the RM3100 DRDY line (if wired)")
    mag_drdy_line: int = param(
        -1,
        ge=-1,
        le=1023,
        doc="line offset of the RM3100 DRDY pin; -1: not wired, STATUS is polled over SPI",
    )
    mag_rate_hz: float = param(
        100.0,
        unit="Hz",
        ge=0.075,
        le=600.0,
        doc="magnetometer rate, rounded up to a TMRC rate (100 gives 146)",
    )
    mag_cycle_count: int = param(
        200, ge=30, le=400, doc="RM3100 cycle count (noise against conversion time)"
    )
    mag_poll_interval_s: float = param(
        0.0005,
        unit="s",
        ge=5e-5,
        le=0.1,
        doc="STATUS polling period while a measurement is due (DRDY not wired)",
    )

    def __post_init__(self) -> None:
        validate(self)


_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_PATH_PROTOCOLS = ("unixsock-stream", "unixpipe", "serial", "vsock")
_HOST_PORT = re.compile(r"(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(\d{1,5})")


def parse_endpoints(value: object) -> tuple[str, ...]:
    """Zenoh endpoints ``<protocol>/<address>``, checked here so that a typo is a
    configuration error naming the key, not a transport failure at start."""
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"expected a list of strings (endpoints), got {value!r}")
    for endpoint in value:
        proto, sep, rest = endpoint.partition("/")
        address = rest.split("?", 1)[0].split("#", 1)[0]
        if not sep or proto not in _HOST_PORT_PROTOCOLS + _PATH_PROTOCOLS:
            known = ", ".join(_HOST_PORT_PROTOCOLS + _PATH_PROTOCOLS)
            raise ValueError(f"{endpoint!r}: expected <protocol>/<address> with one of {known}")
        if proto in _HOST_PORT_PROTOCOLS:
            m = _HOST_PORT.fullmatch(address)
            if m is None or int(m.group(1)) > 65535:
                raise ValueError(
                    f"{endpoint!r}: expected {proto}/<host>:<port>, e.g. {proto}/127.0.0.1:7447"
                )
        elif not address:
            raise ValueError(f"{endpoint!r}: the {proto} endpoint needs an address")
    return tuple(value)


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """``[zenoh]``: the daemon's Zenoh session and key prefix."""

    mode: str = param("peer", choices=("peer", "client"), doc="zenoh session mode")
    listen: tuple[str, ...] = param(
        (DEFAULT_ENDPOINT,),
        parse=parse_endpoints,
        show=list,
        doc="endpoints the daemon listens on",
    )
    connect: tuple[str, ...] = param(
        (),
        parse=parse_endpoints,
        show=list,
        doc="endpoints to connect to (a zenoh router, e.g. tcp/10.0.0.1:7447)",
    )
    multicast_scouting: bool = param(False, doc="UDP multicast discovery (224.0.0.224:7446)")
    prefix: str = param("", doc="key prefix; empty: sinsd/<hostname>")
    control: str = param(
        "local",
        choices=("local", "off", "open"),
        doc="who may use <prefix>/@cfg/config, calibration and reset: local: only processes "
        "that may open control_socket (Zenoh's access control hides them from every network "
        "link); off: nobody (no such queryables); open: anyone the transport admits (logged "
        "as a warning). Status and the data streams stay readable by anyone the transport "
        "admits",
    )
    control_socket: str = param(
        "",
        path=True,
        doc="the Unix socket of control = local (mode 0600); empty: <prefix, '/' as "
        "'_'>.sock in $RUNTIME_DIRECTORY (systemd), else $XDG_RUNTIME_DIR/sinsd, else "
        "/tmp/sinsd-<uid> (created 0700)",
    )
    control_tls: bool = param(
        False,
        doc="control = local also answers over tls/ links, whose peers hold a certificate "
        "of tls_root_ca_certificate (a fleet's router, whose access control then names who "
        "may reach the control keys)",
    )
    tls_root_ca_certificate: str = param(
        "",
        path=True,
        doc="PEM CA certificate of the fleet; with tls_certificate and tls_private_key, "
        "tls/ endpoints use mutual TLS (each side checks the other's certificate)",
    )
    tls_certificate: str = param(
        "", path=True, doc="PEM certificate the daemon presents on tls/ endpoints"
    )
    tls_private_key: str = param("", path=True, doc="PEM (PKCS#8) private key of tls_certificate")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class DaemonConfig:
    """``[daemon]``: publication, health, persistence and real-time settings."""

    publish_rate_hz: float = param(
        0.0,
        unit="Hz",
        ge=0,
        doc="pose rate: 0 publishes every IMU sample, otherwise every round(imu rate / this)-th",
    )
    publish_imu: bool = param(True, doc="publish scaled IMU samples on <prefix>/imu")
    publish_mag: bool = param(True, doc="publish magnetometer samples on <prefix>/mag")
    status_period_s: float = param(
        1.0, unit="s", ge=0.05, le=3600.0, doc="status publication period"
    )
    imu_timeout_s: float = param(
        5.0,
        unit="s",
        gt=0,
        doc="exit with an error (naming the cause the counters show) after this long "
        "without a usable IMU sample",
    )
    stall_s: float = param(
        0.1,
        unit="s",
        gt=0,
        doc="the sampling loop late by this much behind the data-ready edges (samples "
        "missed) counts as a stall: logged and shown in status",
    )
    state_directory: str = param(
        "",
        path=True,
        doc="where a calibration or overrides set over zenoh persist; empty: "
        "$STATE_DIRECTORY (systemd), else $XDG_STATE_HOME/sinsd or ~/.local/state/sinsd",
    )
    sampler: str = param(
        "process",
        choices=("process", "inline"),
        doc="where the chips are read: process (a sampling process of its own, which "
        "neither the navigator nor the publishers nor Zenoh can hold up; it takes the "
        "real-time settings) or inline (the daemon's loop, one process: a single-core "
        "board, or tests that reach into the simulated world)",
    )
    sched_priority: int = param(
        0, ge=0, le=99, doc="SCHED_FIFO priority of the sampling loop; 0: SCHED_OTHER"
    )
    cpu_affinity: tuple[int, ...] = param(
        (), ge=0, le=4095, doc="CPUs the sampling loop may run on; empty: any"
    )
    switch_interval_s: float = param(
        0.001, unit="s", ge=1e-5, le=0.1, doc="GIL switch interval (sys.setswitchinterval)"
    )

    def __post_init__(self) -> None:
        validate(self)


_ROS_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


def _ros_name(what: str, *, absolute: bool = False) -> Any:
    """A parser for a ROS 2 name: a topic (relative, ``imu/data``), a namespace (empty or
    ``/robot1``) or a frame id."""

    def parse(value: object) -> str:
        if not isinstance(value, str):
            raise ValueError(f"expected a string, got {type(value).__name__}")
        if absolute:
            if value and not (value.startswith("/") and _ROS_NAME.fullmatch(value[1:])):
                raise ValueError(f"{what} must be empty or /name[/name...], got {value!r}")
        elif not _ROS_NAME.fullmatch(value):
            raise ValueError(
                f"{what} must be name[/name...] of letters, digits and _, not starting "
                f"with a digit, got {value!r}"
            )
        return value

    return parse


@dataclass(frozen=True, slots=True)
class RecordConfig:
    """``[record]``: the daemon recording itself to MCAP (``sinsd.mcapfile``)."""

    path: str = param(
        "",
        path=True,
        doc="MCAP file to record to while the daemon runs, strftime fields expanded at "
        "each file's start (e.g. /var/lib/sinsd/rec/%Y%m%d-%H%M%S.mcap); empty: no recording",
    )
    rotate_size_mb: float = param(
        0.0, unit="MB", ge=0, doc="start a new file past this size; 0: never"
    )
    rotate_interval_s: float = param(
        0.0, unit="s", ge=0, doc="start a new file after this long; 0: never"
    )
    flush_period_s: float = param(
        1.0,
        unit="s",
        gt=0,
        le=60.0,
        doc="chunks are closed and written out this often: the most a crash can lose",
    )
    compression: str = param("zstd", choices=("zstd", "lz4", "none"), doc="chunk compression")
    ros_messages: bool = param(
        True,
        doc="also record sensor_msgs/Imu, sensor_msgs/MagneticField and nav_msgs/Odometry "
        "(for Foxglove and ROS tools; sinsd's own records are always written)",
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class Ros2Config:
    """``[ros2]``: ROS 2 messages over Zenoh on the keys of rmw_zenoh."""

    enabled: bool = param(False, doc="publish ROS 2 messages for rmw_zenoh subscribers")
    domain_id: int = param(0, ge=0, le=232, doc="ROS_DOMAIN_ID of the receiving nodes")
    namespace: str = param(
        "", parse=_ros_name("namespace", absolute=True), doc="node namespace, e.g. /robot1"
    )
    node_name: str = param("sinsd", parse=_ros_name("node_name"), doc="node name")
    imu_topic: str = param(
        "imu/data", parse=_ros_name("imu_topic"), doc="sensor_msgs/Imu topic (in the namespace)"
    )
    mag_topic: str = param(
        "imu/mag", parse=_ros_name("mag_topic"), doc="sensor_msgs/MagneticField topic"
    )
    odom_topic: str = param("odom", parse=_ros_name("odom_topic"), doc="nav_msgs/Odometry topic")
    world_frame_id: str = param(
        "odom",
        parse=_ros_name("world_frame_id"),
        doc="frame_id of the odometry (the nav frame; ned is published as ENU, REP-103)",
    )
    body_frame_id: str = param(
        "base_link",
        parse=_ros_name("body_frame_id"),
        doc="frame_id of the IMU and field messages and the odometry's child (FLU)",
    )
    attachment: str = param(
        "current",
        choices=("current", "labelled"),
        doc="rmw_zenoh's per-message attachment: current (rmw_zenoh >= 0.2.4 on Jazzy, "
        "Kilted, Rolling) or labelled (Jazzy rmw_zenoh <= 0.2.3)",
    )

    def __post_init__(self) -> None:
        validate(self)


_INJECT_RATES = (
    "checksum",
    "counter_jump",
    "drdy_miss",
    "drdy_drop",
    "imu_spi_error",
    "mag_spi_error",
)
_INJECT_EPISODES = ("imu_dead", "mag_dead", "mag_disturbance", "mag_saturation")
_INJECT_NAMES = (*_INJECT_RATES, "mag_spi_burst", *_INJECT_EPISODES, "time_jump", "seed")
_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_MAG_SPI_BURST = 5


@dataclass(frozen=True, slots=True)
class InjectSpec:
    """``[sim] inject``, parsed: the faults the simulated world injects while it runs.

    Probabilities are drawn at each IMU sample (``mag_spi_error``: at each magnetometer
    measurement) from the injector's own RNG (``seed``). Episodes are (start, duration)
    in seconds and ``time_jump`` times in seconds, all counted from when injection
    starts: the first IMU burst read, once the daemon is up. Falsy when it injects
    nothing; ``str()`` gives the spec back in canonical form.
    """

    checksum: float = 0.0
    """A burst clocked out with a bad checksum."""
    counter_jump: float = 0.0
    """DATA_CNTR skips ahead (as if samples were missed)."""
    drdy_miss: float = 0.0
    """The IMU's data-ready edge is lost on the wire (the kernel never sees it)."""
    drdy_drop: float = 0.0
    """The edge is seen by the kernel but dropped before it is read."""
    imu_spi_error: float = 0.0
    """One IMU SPI transfer fails (EIO)."""
    mag_spi_error: float = 0.0
    """A burst of ``mag_spi_burst`` magnetometer SPI transfers fails (EIO)."""
    mag_spi_burst: int = _MAG_SPI_BURST
    """Transfers in a row each magnetometer SPI error burst fails (5: the driver gives up)."""
    imu_dead: tuple[tuple[float, float], ...] = ()
    """ADIS16470 MISO stuck at zeros from start for duration, then back."""
    mag_dead: tuple[tuple[float, float], ...] = ()
    """RM3100 MISO stuck at zeros from start for duration, then back."""
    mag_disturbance: tuple[tuple[float, float], ...] = ()
    """A 30 µT field offset (nav frame, east) from start for duration."""
    mag_saturation: tuple[tuple[float, float], ...] = ()
    """A 2000 µT field along the body's z (a magnet against the sensor, beyond the RM3100's
    ±800 µT range) from start for duration."""
    time_jump: tuple[float, ...] = ()
    """One IMU edge timestamp 50 ms back at each of these times."""
    seed: int = 0

    def __bool__(self) -> bool:
        return any(getattr(self, n) for n in (*_INJECT_RATES, *_INJECT_EPISODES, "time_jump"))

    def __str__(self) -> str:
        items = [f"{n}={getattr(self, n):.12g}" for n in _INJECT_RATES if getattr(self, n)]
        if self.mag_spi_burst != _MAG_SPI_BURST:
            items.append(f"mag_spi_burst={self.mag_spi_burst}")
        for n in _INJECT_EPISODES:
            items += [f"{n}={t:.12g}+{d:.12g}" for t, d in getattr(self, n)]
        items += [f"time_jump={t:.12g}" for t in self.time_jump]
        if self.seed:
            items.append(f"seed={self.seed}")
        return ",".join(items)

    @classmethod
    def parse(cls, value: object) -> InjectSpec:
        """``name=value,...``: probabilities ``checksum``, ``counter_jump``, ``drdy_miss``,
        ``drdy_drop``, ``imu_spi_error``, ``mag_spi_error`` in [0, 1]; ``mag_spi_burst=N``;
        episodes ``imu_dead``, ``mag_dead``, ``mag_disturbance``, ``mag_saturation`` as
        ``START+DURATION`` (s,
        repeatable); ``time_jump=T`` (s, repeatable); ``seed=N``. ValueError naming the
        item that is wrong."""
        if isinstance(value, InjectSpec):
            return value
        if not isinstance(value, str):
            raise ValueError(f"expected a string of name=value items, got {value!r}")
        kw: dict[str, Any] = {}
        lists: dict[str, list[Any]] = {n: [] for n in (*_INJECT_EPISODES, "time_jump")}
        for item in (x.strip() for x in value.split(",")):
            if not item:
                if value.strip():
                    raise ValueError(f"empty item in {value!r}")
                continue
            name, eq, text = (x.strip() for x in item.partition("="))
            if name not in _INJECT_NAMES:
                near = difflib.get_close_matches(name, _INJECT_NAMES, n=1)
                known = ", ".join(_INJECT_NAMES)
                hint = f"did you mean {near[0]!r}?" if near else f"known: {known}"
                raise ValueError(f"unknown fault {name!r}; {hint}")
            if not eq or not text:
                raise ValueError(f"{name}: needs a value ({name}=...)")
            if name in lists:
                lists[name].append(_inject_times(name, text))
                continue
            if name in kw:
                raise ValueError(f"{name}: given twice")
            if name in _INJECT_RATES:
                p = _inject_number(name, text, "a probability in [0, 1]")
                if not 0.0 <= p <= 1.0:
                    raise ValueError(f"{name}: expected a probability in [0, 1], got {text!r}")
                kw[name] = p
            else:
                low = 1 if name == "mag_spi_burst" else 0
                if not re.fullmatch(r"\d+", text) or int(text) < low:
                    raise ValueError(f"{name}: expected an integer ≥ {low}, got {text!r}")
                kw[name] = int(text)
        return cls(**kw, **{n: tuple(v) for n, v in lists.items()})


def _parse_inject(value: object) -> InjectSpec | None:
    """``[sim] inject``: None for an empty spec (nothing injected), else the spec."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    return InjectSpec.parse(value)


def _inject_number(name: str, text: str, what: str) -> float:
    if not re.fullmatch(_NUMBER, text) or not math.isfinite(float(text)):
        raise ValueError(f"{name}: expected {what}, got {text!r}")
    return float(text)


def _inject_times(name: str, text: str) -> Any:
    if name == "time_jump":
        t = _inject_number(name, text, "a time in s after injection starts")
        if t < 0:
            raise ValueError(f"{name}: the time must be ≥ 0, got {text!r}")
        return t
    m = re.fullmatch(rf"({_NUMBER})\s*\+\s*({_NUMBER})", text)
    if m is None:
        raise ValueError(f"{name}: expected START+DURATION in s (e.g. 30+2), got {text!r}")
    t, d = float(m.group(1)), float(m.group(2))
    if not (math.isfinite(t) and math.isfinite(d) and t >= 0 and d > 0):
        raise ValueError(f"{name}: needs START ≥ 0 and DURATION > 0, got {text!r}")
    return (t, d)


@dataclass(frozen=True, slots=True)
class SimConfig:
    """``[sim]``: the simulated world of ``sinsd run --sim`` and its fault injection."""

    scenario: str = param("chair", choices=SIM_SCENARIOS, doc="scenario of `sinsd run --sim`")
    duration_s: float = param(
        3600.0, unit="s", gt=0, doc="length of the scenario's motion; at rest after it"
    )
    seed: int = param(0, doc="scenario and sensor-error seed")
    mag_drdy_line: bool = param(False, doc="simulate a wired RM3100 DRDY pin")
    ideal_calibration: bool = param(
        True,
        doc="with no calibration configured or set, use the simulated magnetometer's "
        "exact one; false: start uncalibrated, as a new robot does (to try `sinsd "
        "calibrate --live`)",
    )
    imu_dead: str = param(
        "", choices=("", "zeros", "ones"), doc="fault: ADIS16470 MISO stuck at zeros or ones"
    )
    imu_prod_id: int = param(
        -1, ge=-1, le=0xFFFF, doc="fault: PROD_ID the ADIS16470 answers; -1: its own"
    )
    mag_dead: str = param(
        "", choices=("", "zeros", "ones"), doc="fault: RM3100 MISO stuck at zeros or ones"
    )
    mag_revid: int = param(-1, ge=-1, le=0xFF, doc="fault: REVID the RM3100 answers; -1: its own")
    loop_stall_after_s: float = param(
        0.0,
        unit="s",
        ge=0,
        doc="test hook: stall the sampling loop this long after the start; 0: never",
    )
    loop_stall_s: float = param(0.0, unit="s", ge=0, doc="test hook: how long the stall lasts")
    inject: InjectSpec | None = param(
        None,
        parse=_parse_inject,
        show=lambda spec: "" if spec is None else str(spec),
        doc="faults to inject while running, comma-separated name=value (also `sinsd run "
        "--inject`): per-sample probabilities checksum, counter_jump, drdy_miss (IMU "
        "data-ready edge lost on the wire), drdy_drop (dropped by the kernel), imu_spi_error, "
        "mag_spi_error (per magnetometer measurement: a burst of mag_spi_burst, default 5, "
        "failed transfers); episodes START+DURATION in s imu_dead, mag_dead (MISO stuck, then "
        "back), mag_disturbance (30 µT); time_jump=T (one IMU timestamp 50 ms back); seed=N. "
        "Times count from the first IMU burst read. Example: "
        "checksum=0.01,drdy_miss=0.001,imu_dead=30+2",
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class Presets:
    """Keys that choose other values rather than being navigator parameters."""

    calibration: str = param(
        "",
        path=True,
        doc="magcal.toml written by `sinsd calibrate`; relative to this file; empty: uncalibrated",
    )
    profile: str = param(
        "generic",
        choices=tuple(DR_PROFILES),
        doc="presets the keys marked 'profile' that are left unset: generic (rest "
        "detection, ZUPT, drift removal: any vehicle) or chair (the article's rules for a "
        "pushed chair or a slow wheeled robot on a floor)",
    )

    kind: str = param(
        "generic",
        choices=tuple(VEHICLE_KINDS),
        doc="presets the keys marked 'kind' that are left unset (filter = eskf): generic "
        "(no constraint), handheld (stays within reach), chair (planar), wheeled (planar, "
        "no sideways slip)",
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True, eq=False)
class Config:
    """A validated configuration: every section's values, defaults filled in."""

    navigation: NavigatorParams = field(default_factory=NavigatorParams)
    """The navigator's parameters ([navigation] [attitude] [gating] [imu] [magnetometer]
    [dead_reckoning]), the calibration file's hard and soft iron applied."""
    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    ros2: Ros2Config = field(default_factory=Ros2Config)
    presets: Presets = field(default_factory=Presets)
    source: str = "<defaults>"
    """Where it came from (file path or ``<defaults>``)."""
    document: Mapping[str, Mapping[str, Any]] = field(default_factory=lambda: MappingProxyType({}))
    """The keys as given (validated; degrees and relative paths as written), for
    overrides on top of them."""
    base_dir: Path = field(default_factory=Path.cwd)
    """Relative paths in the document are relative to this."""


# -- sections: which fields make up each TOML section -------------------------------------------


@dataclass(frozen=True, slots=True)
class _Part:
    cls: type
    where: str
    """Attribute path from :class:`Config` to the instance holding these fields."""
    prefix: str = ""
    only: tuple[str, ...] | None = None
    rename: Mapping[str, str] = field(default_factory=dict)


_NAV = "navigation"
_DR = "navigation.dead_reckoning"
SECTIONS: Mapping[str, tuple[_Part, ...]] = MappingProxyType(
    {
        "navigation": (
            _Part(
                NavigatorParams,
                _NAV,
                only=(
                    "frame",
                    "align_min_s",
                    "align_max_s",
                    "align_angle_tol_rad",
                    "align_acc_tol_m_s2",
                    "align_acc_tau_s",
                    "mag_max_age_s",
                    "max_gap_s",
                    "realign_gap_s",
                ),
            ),
        ),
        "attitude": (
            _Part(NavigatorParams, _NAV, only=("filter",)),
            _Part(ArticleEkfParams, "navigation.ekf"),
            _Part(WahbaParams, "navigation.wahba"),
        ),
        "eskf": (
            _Part(
                EskfParams,
                "navigation.eskf",
                only=tuple(f for f in EskfParams.__dataclass_fields__ if f not in VEHICLE_KEYS),
            ),
        ),
        "vehicle": (
            _Part(Presets, "presets", only=("kind",)),
            _Part(EskfParams, "navigation.eskf", only=VEHICLE_KEYS),
        ),
        "gating": (_Part(GatingParams, "navigation.gating"),),
        "imu": (_Part(NavigatorParams, _NAV, only=("C_bs_imu",), rename={"C_bs_imu": "mounting"}),),
        "magnetometer": (
            _Part(NavigatorParams, _NAV, only=("C_bs_mag",), rename={"C_bs_mag": "mounting"}),
            _Part(Presets, "presets", only=("calibration",)),
        ),
        "dead_reckoning": (
            _Part(DeadReckoningParams, _DR, only=("enabled",)),
            _Part(Presets, "presets", only=("profile",)),
            _Part(
                DeadReckoningParams,
                _DR,
                only=("integration", "gyro_only_moving", "gyro_only_max_s", "rest_tilt"),
            ),
            _Part(StationaryParams, f"{_DR}.rest", prefix="rest_"),
            _Part(RulesParams, f"{_DR}.rules"),
            _Part(DriftParams, f"{_DR}.drift", prefix="drift_"),
            _Part(UncertaintyParams, f"{_DR}.uncertainty"),
        ),
        "hardware": (_Part(HardwareConfig, "hardware"),),
        "zenoh": (_Part(ZenohConfig, "zenoh"),),
        "daemon": (_Part(DaemonConfig, "daemon"),),
        "sim": (_Part(SimConfig, "sim"),),
        "record": (_Part(RecordConfig, "record"),),
        "ros2": (_Part(Ros2Config, "ros2"),),
    }
)

SECTION_DOCS: Mapping[str, str] = MappingProxyType(
    {
        "navigation": "Frames and the initial static alignment.",
        "attitude": "The attitude filter (the article's EKF) and its observation.",
        "eskf": "The error-state filter (attitude filter = eskf): noise model and tests.",
        "vehicle": "What the vehicle cannot do, as measurements of the error-state filter.",
        "gating": "Loose coupling: when the accelerometer and the magnetometer are used.",
        "imu": "The ADIS16470's mounting.",
        "magnetometer": "The RM3100's mounting and calibration.",
        "dead_reckoning": "Velocity and position from the IMU alone. They drift without bound "
        "unless the vehicle stops now and then: each rest zeroes the velocity, nothing "
        "observes position, and p_var_m2 in the pose says how far it may have drifted since "
        "the last rest.",
        "hardware": "The chips and how they are wired (read at start; restart to change).",
        "zenoh": "The Zenoh session (read at start).",
        "daemon": "Publication, health, persistence, real time (read at start).",
        "sim": "The simulated world of `sinsd run --sim` (read at start).",
        "record": "The daemon recording itself to MCAP (read at start).",
        "ros2": "ROS 2 messages on rmw_zenoh's keys (read at start).",
    }
)

RENAMED: Mapping[str, str] = MappingProxyType(
    {
        "navigation.align_gyro_tol_deg_s": "navigation.align_angle_tol_deg",
        "vehicle.rest_start_rotating": "vehicle.rest_sway_max_deg",
        "eskf.rest_glide_max_s": "vehicle.rest_glide_max_s",
        "dead_reckoning.rest_factor": "dead_reckoning.rest_enter_factor",
        "dead_reckoning.motion_factor": "dead_reckoning.rest_exit_factor",
        "dead_reckoning.drift": "dead_reckoning.drift_enabled",
        "dead_reckoning.pos_offset_sigma_m_s2": "dead_reckoning.acc_offset_sigma_m_s2",
        "dead_reckoning.pos_offset_walk_m_s2_sqrt_s": "dead_reckoning.acc_offset_walk_m_s2_sqrt_s",
    }
)
"""Keys of sinsd 0.1 and their new names (an old key is an error that names the new one)."""

RESTART_SECTIONS = ("hardware", "zenoh", "daemon", "sim", "record", "ros2")
"""Sections a running daemon reads once at start; changing them needs a restart."""


@dataclass(frozen=True, slots=True)
class Key:
    """One configuration key: where its value goes and what it declares."""

    section: str
    name: str
    part: _Part
    field: str
    spec: ParamSpec
    typ: Any
    default: Any

    @property
    def path(self) -> str:
        return f"{self.section}.{self.name}"


def _key_name(part: _Part, name: str, s: ParamSpec) -> str:
    if name in part.rename:
        return part.rename[name]
    if s.angular:
        if "_rad" not in name:
            raise AssertionError(f"angular parameter {part.cls.__name__}.{name} lacks _rad")
        name = name.replace("_rad", "_deg", 1)
    return part.prefix + name


def _build_keys() -> dict[str, dict[str, Key]]:
    out: dict[str, dict[str, Key]] = {}
    for section, parts in SECTIONS.items():
        table = out[section] = {}
        for part in parts:
            defaults = part.cls()
            for f, s, typ in specs(part.cls):
                if not s.config or (part.only is not None and f.name not in part.only):
                    continue
                name = _key_name(part, f.name, s)
                if name in table:
                    raise AssertionError(f"config key {section}.{name} declared twice")
                table[name] = Key(section, name, part, f.name, s, typ, getattr(defaults, f.name))
    return out


KEYS: Mapping[str, Mapping[str, Key]] = MappingProxyType(
    {s: MappingProxyType(t) for s, t in _build_keys().items()}
)
"""Every configuration key by section and name, derived from the declarations."""

_BY_FIELD = {(k.part.where, k.field): k for t in KEYS.values() for k in t.values()}


# -- validation -----------------------------------------------------------------------------


def _fail(source: str, path: str, msg: str) -> ConfigError:
    return ConfigError(f"{source}: {path}: {msg}")


def _unknown(source: str, path: str, name: str, known: list[str]) -> ConfigError:
    if path in RENAMED:
        return _fail(source, path, f"renamed to {RENAMED[path]}")
    elsewhere = [s for s, keys in KEYS.items() if name in keys and f"{s}.{name}" != path]
    if "." in path and elsewhere:
        return _fail(source, path, f"not a key of this section: it belongs in [{elsewhere[0]}]")
    near = difflib.get_close_matches(name, known, n=1)
    hint = f"; did you mean {near[0]!r}?" if near else f"; known: {', '.join(sorted(known))}"
    return _fail(source, path, f"unknown key{hint}")


def _check_key(source: str, key: Key, value: Any, base_dir: Path) -> Any:
    """A TOML value → the stored value (degrees → radians, parsed, path resolved)."""
    s = key.spec
    scale = _DEG if s.angular else 1.0
    if s.parse is not None:
        try:
            return s.parse(value)
        except (ValueError, TypeError, MountingError) as exc:
            raise _fail(source, key.path, str(exc)) from None
    if s.angular and isinstance(value, (int, float)) and not isinstance(value, bool):
        value = value * _DEG
    try:
        v = check(key.path, s, key.typ, value, shown_scale=1.0 / scale)
    except ParamError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    if s.path and v:
        p = Path(v).expanduser()
        v = str(p if p.is_absolute() else (base_dir / p))
    return v


def _show(key: Key, value: Any) -> Any:
    """A stored value as it is written in TOML (radians → degrees)."""
    s = key.spec
    if s.show is not None:
        return s.show(value)
    if s.angular and value is not None:
        return value / _DEG
    if isinstance(value, tuple):
        return list(value)
    return value


def _get(obj: Any, where: str) -> Any:
    for name in where.split("."):
        obj = getattr(obj, name)
    return obj


def from_mapping(
    data: Mapping[str, Any], source: str = "<config>", base_dir: Path | None = None
) -> Config:
    """Validate a parsed TOML document against the declarations."""
    base_dir = base_dir or Path.cwd()
    given: dict[str, dict[str, Any]] = {}
    for section, table in data.items():
        if section not in KEYS:
            raise _unknown(source, section, section, list(KEYS))
        if not isinstance(table, Mapping):
            raise _fail(source, section, "expected a table ([section])")
        out = given[section] = {}
        for name, value in table.items():
            key = KEYS[section].get(name)
            if key is None:
                raise _unknown(source, f"{section}.{name}", name, list(KEYS[section]))
            out[name] = _check_key(source, key, value, base_dir)
    values: dict[str, dict[str, Any]] = {}
    for section, table in given.items():
        for name, v in table.items():
            key = KEYS[section][name]
            values.setdefault(key.part.where, {})[key.field] = v
    profile = values.get("presets", {}).get("profile", Presets().profile)
    for name, v in DR_PROFILES[profile].items():
        for where in (_DR, f"{_DR}.rules", f"{_DR}.uncertainty"):
            if (where, name) in _BY_FIELD:
                values.setdefault(where, {}).setdefault(name, v)
    assert set(DR_PROFILES[profile]) <= set(PROFILE_KEYS)
    kind = values.get("presets", {}).get("kind", Presets().kind)
    for name, v in VEHICLE_KINDS[kind].items():
        values.setdefault("navigation.eskf", {}).setdefault(name, v)
    cfg = _build(Config, "", values, source)
    cal = cfg.presets.calibration
    if cal:
        mag = load_magcal(cal)
        cfg = with_calibration(cfg, mag.hard_iron_uT, mag.soft_iron)
    # The document as written (degrees, relative paths): override() parses it again.
    doc = MappingProxyType({s: MappingProxyType(dict(t)) for s, t in data.items()})
    return dataclasses.replace(cfg, source=source, document=doc, base_dir=base_dir)


def _build(cls: type, where: str, values: Mapping[str, Mapping[str, Any]], source: str) -> Any:
    """``cls`` with the values for ``where``, nested dataclasses built the same way."""
    kwargs = dict(values.get(where, {}))
    for f in dataclasses.fields(cls):
        if f.name not in kwargs and dataclasses.is_dataclass(f.default_factory):
            sub = f"{where}.{f.name}" if where else f.name
            kwargs[f.name] = _build(f.default_factory, sub, values, source)
    try:
        return cls(**kwargs)
    except ParamError as exc:
        # "Class.field: ..." from a dataclass: name the key instead.
        msg = str(exc)
        head, _, rest = msg.partition(": ")
        _, _, name = head.partition(".")
        key = _BY_FIELD.get((where, name))
        raise ConfigError(f"{source}: {key.path if key else head}: {rest}") from None


def with_calibration(cfg: Config, hard_iron_uT: Any, soft_iron: Any) -> Config:
    """``cfg`` with the navigator using this magnetometer calibration (chip axes)."""
    nav = dataclasses.replace(
        cfg.navigation,
        mag_hard_iron_uT=np.array(hard_iron_uT, dtype=float),
        mag_soft_iron=np.array(soft_iron, dtype=float),
    )
    return dataclasses.replace(cfg, navigation=nav)


def calibration_document(hard_iron_uT: Any, soft_iron: Any, **extra: Any) -> dict[str, Any]:
    """A calibration as JSON-ready lists (``hard_iron_uT``, ``soft_iron``), ``extra``
    keys first: what the calibration queryable takes and answers, and recordings keep."""
    return {
        **extra,
        "hard_iron_uT": [float(x) for x in hard_iron_uT],
        "soft_iron": [[float(x) for x in row] for row in soft_iron],
    }


def override(cfg: Config, key_path: str, value: Any, base_dir: Path | None = None) -> Config:
    """A copy of ``cfg`` with one key (``section.key``) set, validated like a file's."""
    section, _, name = key_path.partition(".")
    if section not in KEYS or name not in KEYS[section]:
        raise ConfigError(f"{key_path}: not a configuration key")
    if base_dir is not None and KEYS[section][name].spec.path and value:
        p = Path(value).expanduser()
        value = str(p if p.is_absolute() else base_dir / p)
    doc = merge_overrides(cfg.document, {section: {name: value}})
    return from_mapping(doc, cfg.source, cfg.base_dir)


def load(path: str | Path | None) -> Config:
    """Read and validate a TOML file; ``None`` gives the defaults."""
    if path is None:
        return from_mapping({}, "<defaults>")
    path = Path(path)
    return from_mapping(read_toml(path), str(path), path.resolve().parent)


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a plain dict (not validated); ConfigError naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (UTF-8)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def to_document(cfg: Config) -> dict[str, dict[str, Any]]:
    """Every key's effective value as written in TOML (degrees, strings, lists); JSON-ready
    too (the daemon's ``@cfg/config`` answer)."""
    return {
        section: {
            name: _show(key, _get(cfg, f"{key.part.where}.{key.field}"))
            for name, key in table.items()
        }
        for section, table in KEYS.items()
    }


# -- the documented example -------------------------------------------------------------------

_EXAMPLE_HEADER = """\
sinsd configuration: /etc/sinsd/sinsd.toml for the systemd service.

Every key is optional: a commented line shows the key with its default, then its unit
and meaning. Unknown keys and wrong types are errors naming the key (exit status 2).
Degrees only in keys ending _deg or _deg_s. Relative paths are relative to this file. A
calibration or overrides set over Zenoh while the daemon runs are kept in the state
directory (/var/lib/sinsd) and win over this file; `sinsd status` says which
calibration is in use.

Generated from the parameter declarations by `python -m sinsd.config > systemd/sinsd.toml`;
a test keeps it equal to them."""


def _toml_default(key: Key) -> str:
    return _toml_value(_show(key, key.default)) if key.default is not None else ""


SERVICE_EXAMPLE: Mapping[str, Any] = MappingProxyType(
    {
        "hardware.imu_spi_device": "/dev/spidev0.0",
        "hardware.imu_drdy_chip": "/dev/gpiochip0",
        "hardware.imu_drdy_line": 24,
        "hardware.imu_rate_hz": 200.0,
        "hardware.mag_spi_device": "/dev/spidev0.1",
        "hardware.mag_rate_hz": 100.0,
        "daemon.sched_priority": 40,
    }
)
"""Keys ``systemd/sinsd.toml`` sets: the wiring to edit, and the unit's real-time priority
(within its LimitRTPRIO)."""


def example_toml(set_keys: Mapping[str, Any] = SERVICE_EXAMPLE) -> str:
    """The documented configuration: every key with its default, commented out unless
    ``set_keys`` (``section.key`` → value) sets it."""
    wrap = textwrap.TextWrapper(width=92, initial_indent="#     ", subsequent_indent="#     ")
    lines = [f"# {x}".rstrip() for x in _EXAMPLE_HEADER.splitlines()]
    unknown = set(set_keys) - {k.path for t in KEYS.values() for k in t.values()}
    if unknown:
        raise ConfigError(f"example_toml: unknown keys {sorted(unknown)}")
    for section, table in KEYS.items():
        lines += ["", f"[{section}]"]
        lines += [f"# {x}" for x in textwrap.wrap(SECTION_DOCS[section], 90)]
        for name, key in table.items():
            s = key.spec
            if key.path in set_keys:
                assign = f"{name} = {_toml_value(set_keys[key.path])}"
            else:
                value = _toml_default(key)
                assign = f"# {name} = {value}" if value else f"# {name} ="
            unit = _DEG_UNITS.get(s.unit, s.unit)
            doc = s.doc + (f" [{unit}]" if unit else "")
            if s.profile:
                presets = ", ".join(
                    f"{p}: {_toml_value(_show(key, v[key.field]))}"
                    for p, v in DR_PROFILES.items()
                    if key.field in v
                )
                doc += f" (profile; {presets})" if presets else " (profile)"
            if key.part.cls is EskfParams and any(key.field in v for v in VEHICLE_KINDS.values()):
                kinds = ", ".join(
                    f"{k}: {_toml_value(_show(key, v[key.field]))}"
                    for k, v in VEHICLE_KINDS.items()
                    if key.field in v
                )
                doc += f" (kind; {kinds})"
            lines.append(assign)
            lines += wrap.wrap(doc)
    return "\n".join(lines) + "\n"


_DEG_UNITS = {"rad": "°", "rad/s": "°/s", "rad/s/√s": "°/s/√s"}


# -- magnetometer calibration file ------------------------------------------------------

_MAGCAL_KEYS = ("hard_iron_uT", "soft_iron", "radius_uT", "rms_residual_uT", "coverage", "samples")


def load_magcal(path: str | Path) -> MagCalibration:
    """A calibration written by ``write_magcal`` (its ``[magnetometer]`` table)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read calibration: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: calibration is not a text file (TOML)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: calibration is not valid TOML: {exc}") from None
    table = data.get("magnetometer")
    src = str(path)
    if not isinstance(table, Mapping):
        raise ConfigError(f"{src}: no [magnetometer] table")
    for name in table:
        if name not in _MAGCAL_KEYS:
            raise _unknown(src, f"magnetometer.{name}", name, list(_MAGCAL_KEYS))
    for name in ("hard_iron_uT", "soft_iron"):
        if name not in table:
            raise _fail(src, f"magnetometer.{name}", "missing")
    try:
        h = np.array(table["hard_iron_uT"], dtype=float)
        S = np.array(table["soft_iron"], dtype=float)
    except (TypeError, ValueError):
        raise _fail(src, "magnetometer", "hard_iron_uT and soft_iron must be numeric") from None
    if h.shape != (3,) or not np.all(np.isfinite(h)):
        raise _fail(src, "magnetometer.hard_iron_uT", f"expected 3 finite numbers, got {h}")
    if S.shape != (3, 3) or not np.all(np.isfinite(S)):
        raise _fail(src, "magnetometer.soft_iron", "expected a finite 3×3 matrix")
    if np.linalg.det(S) <= 0 or np.linalg.cond(S) > 100:
        raise _fail(
            src,
            "magnetometer.soft_iron",
            "is singular, a reflection or badly conditioned (cond > 100): recalibrate",
        )

    def num(name: str, default: float) -> float:
        v = table.get(name, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _fail(src, f"magnetometer.{name}", f"expected a number, got {v!r}")
        return float(v)

    radius = num("radius_uT", float("nan"))
    rms = num("rms_residual_uT", float("nan"))
    coverage = num("coverage", float("nan"))
    samples = int(num("samples", 0))
    try:
        return MagCalibration(
            hard_iron_uT=h,
            soft_iron=S,
            radius_uT=radius,
            rms_residual_uT=rms,
            rms_residual_pct=100.0 * rms / radius if radius > 0 else float("nan"),
            coverage=coverage,
            condition=float(np.linalg.cond(S)),
            samples=samples,
        )
    except ValueError as exc:  # e.g. a soft iron that is not symmetric positive definite
        raise _fail(src, "magnetometer", str(exc)) from None


def _toml_list(v: np.ndarray) -> str:
    return "[" + ", ".join(format(float(x), ".9g") for x in v) + "]"


def write_magcal(path: str | Path, cal: MagCalibration, note: str = "") -> None:
    """Write a calibration as TOML: m_cal = soft_iron · (m − hard_iron_uT)."""
    rows = ",\n    ".join(_toml_list(r) for r in cal.soft_iron)
    lines = [f"# {line}" for line in note.splitlines()] if note else []
    lines += [
        "# sinsd magnetometer calibration: m_cal = soft_iron · (m_raw − hard_iron_uT), "
        "chip axes, µT",
        "[magnetometer]",
        f"hard_iron_uT = {_toml_list(cal.hard_iron_uT)}",
        f"soft_iron = [\n    {rows},\n]",
        f"radius_uT = {cal.radius_uT:.6g}",
        f"rms_residual_uT = {cal.rms_residual_uT:.6g}",
        f"coverage = {cal.coverage:.4g}",
        f"samples = {cal.samples}",
    ]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


# -- the daemon: runtime overrides, state, endpoints ----------------------------------------


def merge_overrides(
    base: Mapping[str, Any], overrides: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any]:
    """``base`` (a parsed document) with each ``overrides[section][key]`` set on top."""
    out: dict[str, Any] = {k: dict(v) if isinstance(v, Mapping) else v for k, v in base.items()}
    for section, table in overrides.items():
        target = out.setdefault(section, {})
        if isinstance(target, dict) and isinstance(table, Mapping):
            target.update(table)
        else:
            out[section] = table
    return out


def load_with_overrides(
    path: str | Path | None,
    overrides: Mapping[str, Mapping[str, Any]],
    overrides_source: str = "<overrides>",
) -> Config:
    """``load(path)`` with runtime overrides on top; each layer's errors name its source."""
    base = {} if path is None else read_toml(path)
    base_dir = Path.cwd() if path is None else Path(path).resolve().parent
    from_mapping(overrides, overrides_source, base_dir)  # unknown keys, types: named here
    source = "<defaults>" if path is None else str(path)
    return from_mapping(merge_overrides(base, overrides), source, base_dir)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ConfigError(f"cannot write the non-finite number {v!r} to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string
    if isinstance(v, (list, tuple, np.ndarray)):
        return (
            "["
            + ", ".join(_toml_value(x) for x in (v.tolist() if hasattr(v, "tolist") else v))
            + "]"
        )
    raise ConfigError(f"cannot write {type(v).__name__} {v!r} to TOML")


def dump_toml(doc: Mapping[str, Mapping[str, Any]], note: str = "") -> str:
    """A ``{section: {key: value}}`` document as TOML text (numbers, strings, lists)."""
    lines = [f"# {line}" for line in note.splitlines()]
    for section, table in doc.items():
        lines.append(f"[{section}]")
        lines.extend(f"{key} = {_toml_value(value)}" for key, value in table.items())
    return "\n".join(lines) + "\n"


def state_directory(cfg: Config, environ: Mapping[str, str] | None = None) -> Path:
    """Where runtime state persists: ``daemon.state_directory``, else systemd's
    ``$STATE_DIRECTORY`` (its first entry), else ``$XDG_STATE_HOME/sinsd``, else
    ``~/.local/state/sinsd``."""
    env = os.environ if environ is None else environ
    if cfg.daemon.state_directory:
        return Path(cfg.daemon.state_directory)
    if env.get("STATE_DIRECTORY"):
        return Path(env["STATE_DIRECTORY"].split(":")[0])
    if env.get("XDG_STATE_HOME"):
        return Path(env["XDG_STATE_HOME"]) / "sinsd"
    return Path.home() / ".local" / "state" / "sinsd"


_WILDCARD_HOSTS = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}


def client_endpoints(cfg: Config) -> tuple[str, ...]:
    """Endpoints a local client connects to for the daemon this configuration runs: the
    daemon's ``connect`` endpoints (a router) if any, else its ``listen`` endpoints with
    wildcard addresses turned into loopback."""
    z = cfg.zenoh
    if z.connect:
        return tuple(z.connect)
    out = []
    for endpoint in z.listen:
        proto, sep, rest = endpoint.partition("/")
        host, colon, port = rest.rpartition(":")
        if sep and colon and host in _WILDCARD_HOSTS:
            endpoint = f"{proto}/{_WILDCARD_HOSTS[host]}:{port}"
        out.append(endpoint)
    return tuple(out)


if __name__ == "__main__":
    sys.stdout.write(example_toml())
