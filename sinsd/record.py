"""Recording sinsd to MCAP, and what a replay takes back from a recording.

:class:`RecorderSink` is the daemon recording itself (``[record]``): a pipeline sink, so
the file holds exactly what the navigator was given, from the first sample on.
:func:`record_zenoh` is ``sinsd record``: one subscriber on ``<prefix>/*`` of a running
daemon, so the streams keep the order in which the daemon published them. Both write
through :class:`sinsd.mcapfile.McapWriter`; :func:`recorded_config` gives a replay the
configuration and calibration the recording was made with.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import socket
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sinsd import __version__, config, mcapfile, rosmsg
from sinsd.config import Config, ConfigError, RecordConfig
from sinsd.conventions import NS_PER_S
from sinsd.nav.navigator import Navigator
from sinsd.pipeline import Pipeline
from sinsd.samples import ImuSample, MagSample, NavSolution

__all__ = [
    "RecorderSink",
    "ZenohRecording",
    "feed",
    "metadata",
    "record_zenoh",
    "recorded_config",
    "ros_view",
]

log = logging.getLogger("sinsd")


def ros_view(cfg: Config) -> rosmsg.RosView:
    """The standard ROS messages of ``cfg``'s frames, mounting and calibration."""
    p, r = cfg.navigation, cfg.ros2
    return rosmsg.RosView(
        p.frame,
        world_frame_id=r.world_frame_id,
        body_frame_id=r.body_frame_id,
        C_bs_imu=p.C_bs_imu,
        C_bs_mag=p.C_bs_mag,
        mag_hard_iron_uT=p.mag_hard_iron_uT,
        mag_soft_iron=p.mag_soft_iron,
    )


def _calibration_json(cfg: Config, source: str) -> str:
    p = cfg.navigation
    return json.dumps(
        config.calibration_document(p.mag_hard_iron_uT, p.mag_soft_iron, source=source)
    )


_CAL_KEY = ("magnetometer", "calibration")


def _portable(doc: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """A configuration document without what belongs to the robot it came from: the
    calibration file (its values travel as ``sinsd.calibration``) and unset keys."""
    return {
        s: {k: v for k, v in t.items() if v is not None and (s, k) != _CAL_KEY}
        for s, t in doc.items()
    }


def _config_toml(doc: Mapping[str, Mapping[str, Any]]) -> str:
    return config.dump_toml(_portable(doc), "sinsd: the effective configuration of this recording")


def metadata(
    *,
    recorder: str,
    prefix: str,
    imu_period_s: float | None,
    nav_frame: str,
    config_doc: Mapping[str, Mapping[str, Any]] | None,
    config_source: str,
    calibration_json: str | None,
    from_start: bool,
) -> dict[str, dict[str, str]]:
    """The MCAP metadata records of a recording (``sinsd.mcapfile``)."""
    out = {
        "sinsd": {
            "format": mcapfile.FORMAT_VERSION,
            "version": __version__,
            "recorder": recorder,
            "prefix": prefix,
            "hostname": socket.gethostname(),
            "imu_period_s": "" if imu_period_s is None else repr(imu_period_s),
            "nav_frame": nav_frame,
            "from_start": "true" if from_start else "false",
            "started_wall_ns": str(time.time_ns()),
        }
    }
    if config_doc is not None:
        out["sinsd.config"] = {"toml": _config_toml(config_doc), "source": config_source}
    if calibration_json is not None:
        out["sinsd.calibration"] = {"json": calibration_json}
    return out


def recorded_config(rec: mcapfile.McapRecording) -> Config:
    """The configuration and calibration ``rec`` was recorded with.

    Raises ConfigError when the recording has none, or one this sinsd cannot read."""
    text = rec.config_toml
    if text is None:
        raise ConfigError(
            f"{rec.path}: the recording holds no configuration (recorded without access to "
            "the daemon's config queryable): give one with --config"
        )
    cfg = _config_from(text, f"{rec.path} (recorded configuration)")
    cal = rec.calibration
    if cal is not None:
        try:
            cfg = config.with_calibration(cfg, cal["hard_iron_uT"], cal["soft_iron"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{rec.path}: recorded calibration: {exc}") from None
    return cfg


def feed(pipeline: Pipeline, rec: mcapfile.McapRecording) -> int:
    """Replay ``rec`` through ``pipeline`` as the daemon ran it: a calibration set, a
    configuration set (navigator restarted) or a reset during the recording applied
    where the daemon did it. Returns how many such events there were."""
    n = 0
    for item in rec.samples(events=True):
        if isinstance(item, ImuSample):
            pipeline.imu(item)
        elif isinstance(item, MagSample):
            pipeline.mag(item)
        else:
            n += 1
            nav = pipeline.nav
            if isinstance(item, mcapfile.Recalibration):
                if nav is not None:
                    nav.set_calibration(np.array(item.hard_iron_uT), np.array(item.soft_iron))
            elif isinstance(item, mcapfile.Restart):
                cfg = _config_from(
                    item.config_toml, f"{rec.path} (configuration set while recording)"
                )
                cal = item.calibration
                cfg = config.with_calibration(cfg, cal.hard_iron_uT, cal.soft_iron)
                pipeline.nav = Navigator(cfg.navigation)
            elif nav is not None:
                nav.reset()
    return n


def _config_from(text: str, where: str) -> Config:
    import tomllib

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    eskf = doc.get("eskf")
    if isinstance(eskf, dict) and eskf.get("kernel") == "numba":
        from sinsd.nav import kernels

        compiled, why = kernels.compiled()
        if compiled is None:
            # The robot had numba, this machine has not: the Python path gives the same
            # numbers (to rounding), so the recording still replays as it ran.
            eskf["kernel"] = "auto"
            log.warning(
                '%s: [eskf] kernel = "numba" cannot run here (%s); replayed with "auto", '
                "the same filter in Python",
                where,
                why,
            )
    return config.from_mapping(doc, where)


def _expand(pattern: str) -> Path:
    """``pattern`` with its strftime fields, ``-1``, ``-2``… added until no file has the
    name: a restart in the same second, or a fixed path, never truncates a recording (a
    device or FIFO is written as it is)."""
    path = Path(time.strftime(pattern))
    k = 0
    name = path
    while name.is_file():
        k += 1
        name = path.with_name(f"{path.stem}-{k}{path.suffix}")
    return name


class RecorderSink:
    """The daemon's own recording: a :class:`sinsd.pipeline.Sink` writing MCAP, a new file
    past ``rotate_size_mb`` or ``rotate_interval_s``.

    ``decimation`` is the publisher's (the same poses, with the same sequence numbers);
    ``noise_var`` gives the navigator's per-sample noise for ``/imu/data``. A file that
    cannot be opened at start is a ConfigError naming ``record.path``; one that cannot be
    written later (disk full, directory gone) ends the recording, logged and kept in
    :attr:`failed`, and navigation and publication go on.
    """

    def __init__(
        self,
        rc: RecordConfig,
        cfg: Config,
        *,
        prefix: str,
        imu_period_s: float,
        calibration_source: str,
        decimation: int = 1,
        noise_var: Callable[[], tuple[float, float]] = lambda: (0.0, 0.0),
    ) -> None:
        self.rc = rc
        self.wall_offset_ns = time.time_ns() - time.monotonic_ns()
        self.failed = ""
        self.files: list[Path] = []
        self._cfg = cfg
        self._prefix = prefix
        self._period_s = imu_period_s
        self._cal_source = calibration_source
        self._decimation = max(1, decimation)
        self._countdown = 0
        self._noise_var = noise_var
        self._seq = {"imu": 0, "mag": 0, "pose": 0, "status": 0}
        self._rotate_bytes = int(rc.rotate_size_mb * 1e6)
        self._rotate_ns = round(rc.rotate_interval_s * NS_PER_S)
        self._file_t0_ns: int | None = None
        self._writer: mcapfile.McapWriter | None = None
        try:
            self._open()
        except OSError as exc:
            # At start a recording that cannot be made is a configuration to fix.
            where = exc.filename or rc.path
            raise ConfigError(
                f"record.path: {where}: cannot record there: {exc.strerror or exc}"
            ) from None

    def _open(self) -> None:
        cfg = self._cfg
        path = _expand(self.rc.path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = metadata(
            recorder="sinsd run ([record])",
            prefix=self._prefix,
            imu_period_s=self._period_s,
            nav_frame=cfg.navigation.frame,
            config_doc=config.to_document(cfg),
            config_source=cfg.source,
            calibration_json=_calibration_json(cfg, self._cal_source),
            from_start=not self.files,
        )
        self._writer = mcapfile.McapWriter(
            path,
            nav_frame=cfg.navigation.frame,
            view=ros_view(cfg) if self.rc.ros_messages else None,
            metadata=meta,
            compression=self.rc.compression,
            flush_period_s=self.rc.flush_period_s,
        )
        self.files.append(path)
        self._file_t0_ns = None
        log.info("recording to %s", path)

    def _fail(self, exc: BaseException) -> None:
        self.failed = f"{self.files[-1] if self.files else self.rc.path}: {exc}"
        log.error("recording stopped: %s", self.failed)
        w, self._writer = self._writer, None
        if w is not None:
            with contextlib.suppress(OSError, ValueError):
                w.close()

    def imu(self, s: ImuSample) -> None:
        w = self._writer
        if w is None:
            return
        n = self._seq["imu"]
        self._seq["imu"] = n + 1
        try:
            w.imu_raw(
                n, s.t_ns, s.t_ns + self.wall_offset_ns, s.omega_s_rad_s, s.f_s_m_s2,
                s.temp_c, s.missed, s.diag,
            )  # fmt: skip
        except (OSError, ValueError) as exc:
            self._fail(exc)

    def mag(self, s: MagSample) -> None:
        w = self._writer
        if w is None:
            return
        n = self._seq["mag"]
        self._seq["mag"] = n + 1
        try:
            w.mag_raw(n, s.t_ns, s.t_ns + self.wall_offset_ns, s.t_sigma_ns, s.mag_s_uT)
        except (OSError, ValueError) as exc:
            self._fail(exc)

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        if self._countdown:
            self._countdown -= 1
            return
        self._countdown = self._decimation - 1
        n = self._seq["pose"]
        self._seq["pose"] = n + 1
        w = self._writer
        if w is None:
            return
        try:
            w.pose(n, sol, s.t_ns + self.wall_offset_ns, s.f_s_m_s2, self._noise_var())
            if self._file_t0_ns is None:
                self._file_t0_ns = s.t_ns
            if (self._rotate_bytes and w.size_bytes >= self._rotate_bytes) or (
                self._rotate_ns and s.t_ns - self._file_t0_ns >= self._rotate_ns
            ):
                w.close()
                self._open()
        except (OSError, ValueError) as exc:
            self._fail(exc)

    def status(self, t_ns: int, doc_json: bytes) -> None:
        w = self._writer
        if w is None:
            return
        n = self._seq["status"]
        self._seq["status"] = n + 1
        try:
            w.status(n, t_ns, t_ns + self.wall_offset_ns, doc_json)
        except (OSError, ValueError) as exc:
            self._fail(exc)

    def restarted(self, cfg: Config, source: str) -> None:
        """The navigator restarted with ``cfg`` (a configuration set): a replay restarts
        there too, with this configuration and calibration."""
        self._cfg, self._cal_source = cfg, source
        w = self._writer
        if w is None:
            return
        p = cfg.navigation
        w.set_calibration(p.mag_hard_iron_uT, p.mag_soft_iron)
        doc = {"toml": _config_toml(config.to_document(cfg)),
               "calibration": _calibration_json(cfg, source)}  # fmt: skip
        try:
            w.add_metadata("sinsd.restart", doc)
        except (OSError, ValueError) as exc:
            self._fail(exc)

    def reset(self) -> None:
        """The navigator was told to align again: so is a replay, there."""
        w = self._writer
        if w is not None:
            try:
                w.add_metadata("sinsd.reset", {})
            except (OSError, ValueError) as exc:
                self._fail(exc)

    @property
    def size_bytes(self) -> int:
        """Size of the file being written (0 once stopped)."""
        w = self._writer
        return w.size_bytes if w is not None else 0

    def set_calibration(self, cfg: Config, source: str) -> None:
        """A calibration set while recording: the field messages use it from here on,
        and a replay applies it where it was set. A write that fails ends the recording
        (as any other), never the caller."""
        self._cfg, self._cal_source = cfg, source
        w = self._writer
        if w is not None:
            p = cfg.navigation
            w.set_calibration(p.mag_hard_iron_uT, p.mag_soft_iron)
            try:
                w.add_metadata("sinsd.calibration", {"json": _calibration_json(cfg, source)})
            except (OSError, ValueError) as exc:
                self._fail(exc)

    def close(self) -> None:
        w, self._writer = self._writer, None
        if w is not None:
            try:
                w.close()
            except OSError as exc:
                log.error("closing the recording %s failed: %s", self.files[-1], exc)


# --- sinsd record ------------------------------------------------------------------------------


class ZenohRecording:
    """What :func:`record_zenoh` did: counts per stream, gaps, the file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.counts = {"imu": 0, "mag": 0, "pose": 0, "status": 0}
        self.gaps = {"imu": 0, "mag": 0, "pose": 0}
        self.malformed = 0
        self.config_note = ""


_RECORD_DEFAULTS = RecordConfig()
"""``[record]``'s defaults, which ``sinsd record`` uses too."""

_MATCH_WINDOW = 64
"""IMU samples remembered for the poses that arrive after them, and poses kept waiting."""


def record_zenoh(
    out: str | Path,
    *,
    prefix: str,
    connect: tuple[str, ...] | None,
    duration_s: float | None,
    stop: threading.Event | None = None,
    fetch: Callable[[str], Any] | None = None,
    compression: str = _RECORD_DEFAULTS.compression,
    flush_period_s: float = _RECORD_DEFAULTS.flush_period_s,
    ros_messages: bool = True,
    on_progress: Callable[[ZenohRecording], None] | None = None,
) -> ZenohRecording:
    """Record a running daemon's streams under ``prefix`` to ``out`` until ``duration_s``
    or ``stop``. ``fetch(name)`` asks the daemon's queryable ``name`` (config,
    calibration) and returns its JSON value or None; without it, or without an answer,
    the file holds no configuration."""
    import zenoh

    from sinsd.transport import wire
    from sinsd.transport.session import ZenohSettings, open_session

    path = Path(out)
    result = ZenohRecording(path)
    cfg_doc = fetch("config") if fetch else None
    cal_doc = fetch("calibration") if fetch else None
    cfg: Config | None = None
    if isinstance(cfg_doc, dict) and isinstance(cfg_doc.get("values"), dict):
        values = cfg_doc["values"]
        try:
            cfg = config.from_mapping(_portable(values), "the daemon's configuration")
        except ConfigError as exc:
            result.config_note = f"the daemon's configuration is not readable here: {exc}"
            cfg = None
        if cfg is not None and isinstance(cal_doc, dict):
            try:
                cfg = config.with_calibration(cfg, cal_doc["hard_iron_uT"], cal_doc["soft_iron"])
            except (KeyError, TypeError, ValueError) as exc:
                result.config_note = f"the daemon's calibration is not readable: {exc}"
    else:
        result.config_note = (
            "no configuration from the daemon (its config queryable did not answer here): "
            "replay will need --config"
        )
    nav_frame = cfg.navigation.frame if cfg is not None else "enu"
    period = 1.0 / cfg.hardware.imu_rate_hz if cfg is not None else None
    meta = metadata(
        recorder="sinsd record",
        prefix=prefix,
        imu_period_s=period,
        nav_frame=nav_frame,
        config_doc=config.to_document(cfg) if cfg is not None else None,
        config_source=str(cfg_doc.get("source", "")) if isinstance(cfg_doc, dict) else "",
        calibration_json=json.dumps(cal_doc) if isinstance(cal_doc, dict) else None,
        from_start=False,
    )
    queue: collections.deque[tuple[str, bytes]] = collections.deque()
    cond = threading.Condition()

    def on_sample(sample: zenoh.Sample) -> None:  # Zenoh thread: hand over, in order
        with cond:
            queue.append((str(sample.key_expr).rpartition("/")[2], sample.payload.to_bytes()))
            cond.notify()

    session = open_session(ZenohSettings.for_client(connect))
    try:
        writer = mcapfile.McapWriter(
            path,
            nav_frame=nav_frame,
            view=ros_view(cfg) if (ros_messages and cfg is not None) else None,
            metadata=meta,
            compression=compression,
            flush_period_s=flush_period_s,
        )
    except BaseException:
        session.close()
        raise
    last_seq: dict[str, int] = {}
    # A pose travels at a higher Zenoh priority than its IMU sample and may arrive first:
    # it waits (a few at most) for the sample's specific force, which /imu/data needs.
    recent_f: collections.OrderedDict[int, Any] = collections.OrderedDict()
    waiting: collections.OrderedDict[int, Any] = collections.OrderedDict()
    counts, gaps = result.counts, result.gaps
    try:
        sub = session.declare_subscriber(
            f"{prefix}/*", zenoh.handlers.Callback(on_sample, indirect=False)
        )
        t_end = None if duration_s is None else time.monotonic() + duration_s
        t_report = time.monotonic() + 1.0
        t_status = 0
        t_last_ns = 0  # the daemon's clock: the writer's flush period counts on it
        while not (stop is not None and stop.is_set()):
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            with cond:
                if not queue:
                    cond.wait(0.2)
                items = list(queue)
                queue.clear()
            for name, payload in items:
                try:
                    if name == "imu":
                        m = wire.decode_imu(payload)
                        writer.imu_raw(
                            m.seq, m.t_ns, m.wall_ns, m.omega_s_rad_s, m.f_s_m_s2, m.temp_c,
                            m.missed,
                        )  # fmt: skip
                        recent_f[m.t_ns] = m.f_s_m_s2
                        if len(recent_f) > _MATCH_WINDOW:
                            recent_f.popitem(last=False)
                        pm = waiting.pop(m.t_ns, None)
                        if pm is not None:
                            writer.pose(pm.seq, pm, pm.wall_ns, m.f_s_m_s2)
                        t_last_ns = m.t_ns
                    elif name == "mag":
                        g = wire.decode_mag(payload)
                        writer.mag_raw(g.seq, g.t_ns, g.wall_ns, g.t_sigma_ns, g.mag_s_uT)
                        m = g  # type: ignore[assignment]
                    elif name == "pose":
                        pm = wire.decode_pose(payload)
                        f = recent_f.get(pm.t_ns)
                        if f is not None:
                            writer.pose(pm.seq, pm, pm.wall_ns, f)
                        else:
                            waiting[pm.t_ns] = pm
                            if len(waiting) > _MATCH_WINDOW:
                                _, old = waiting.popitem(last=False)
                                writer.pose(old.seq, old, old.wall_ns)
                        m = pm  # type: ignore[assignment]
                    elif name == "status":
                        wire.decode_status(payload)
                        t_status += 1
                        writer.status(t_status, t_last_ns, time.time_ns(), payload)
                        counts["status"] += 1
                        continue
                    else:
                        continue
                except wire.WireError:
                    result.malformed += 1
                    continue
                counts[name] += 1
                prev = last_seq.get(name)
                if prev is not None and m.seq > prev + 1:
                    gaps[name] += m.seq - prev - 1
                last_seq[name] = m.seq
            if on_progress is not None and now >= t_report:
                t_report = now + 1.0
                on_progress(result)
        sub.undeclare()
        for pm in waiting.values():
            writer.pose(pm.seq, pm, pm.wall_ns)
    finally:
        session.close()
        writer.close()
    return result
