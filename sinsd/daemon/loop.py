"""The running daemon: start-up, the asyncio loop over the sensors, status and queries.

Start-up, in order: configuration (:class:`~sinsd.daemon.control.Settings`); the sensors
through a factory (spidev/gpiod, or the simulated world with ``--sim``), chips probed and
configured; the navigator and the pipeline; the Zenoh session with its publishers,
liveliness token and queryables; ``gc.freeze()``; optional SCHED_FIFO and CPU affinity.
Any failure there is a clear message and a non-zero exit (2 for configuration, 1 for
hardware or transport).

Then one asyncio loop on one thread. With ``[daemon] sampler = "process"`` (the default)
the chips are read in a sampling process of their own (``sinsd.daemon.sampler``: the
factory, ``open_sensors`` and ``run_sync`` there, SCHED_FIFO and CPU affinity applied to
it), which hands each sample over a pipe; the loop watches the pipe with
``loop.add_reader`` and runs one pipeline step (navigator, publications) per sample, in
the order they were read. With ``"inline"`` the loop reads the chips itself: the
ADIS16470's data-ready fd is watched, each edge one burst read stamped with the kernel's
edge time and one pipeline step; the RM3100 is read on its DRDY edge where that pin is
wired, and otherwise polled from timers at the times its driver asks for
(``Rm3100.next_poll_ns``), the same methods ``sinsd simulate`` calls. Status once a period
(``<prefix>/status``, ``STATUS=`` to systemd); ``READY=1`` once aligned; ``WATCHDOG=1``
from the IMU handler itself, so a stalled loop or a silent sensor gets the service
restarted. SIGTERM and SIGINT stop the loop: readers removed, the magnetometer's
continuous mode stopped, lines released, the Zenoh session closed, exit 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import logging
import signal
import sys
import time
from collections.abc import Mapping
from typing import Any

from sinsd.config import ConfigError
from sinsd.conventions import NS_PER_S
from sinsd.daemon import realtime
from sinsd.daemon.control import Queries, Settings, zenoh_access
from sinsd.daemon.factory import HardwareFactory, SimFactory, open_sensors
from sinsd.daemon.health import Health
from sinsd.daemon.publish import Publisher, Ros2Sink
from sinsd.daemon.sampler import SamplerError, SamplerProcess
from sinsd.daemon.sensors import Sensors, stall_hook
from sinsd.hw.bus import DataReadyTimeoutError, HardwareError
from sinsd.nav import kernels
from sinsd.nav.navigator import Navigator
from sinsd.pipeline import Fanout, Pipeline
from sinsd.samples import ImuSample, MagSample
from sinsd.transport import status as st
from sinsd.transport.sdnotify import SdNotifier
from sinsd.transport.session import (
    DaemonTransport,
    Keys,
    TransportError,
    default_prefix,
    open_session,
    reply_error,
)

__all__ = ["EXIT_CONFIG", "EXIT_FAILURE", "Daemon"]

log = logging.getLogger("sinsd")

EXIT_FAILURE = 1
"""Hardware, transport or run-time failure (systemd restarts the service)."""
EXIT_CONFIG = 2
"""Bad configuration (the unit's RestartPreventExitStatus: restarting cannot help)."""


class Daemon:
    """One running sinsd: sensors, pipeline, transport, and the asyncio loop over them."""

    def __init__(
        self,
        config_path: str | None,
        notifier: SdNotifier,
        *,
        sim: bool = False,
        scenario: str | None = None,
        inject: str | None = None,
        environ: Mapping[str, str] | None = None,
    ) -> None:
        self.notifier = notifier
        self.settings = Settings(config_path, sim=sim, environ=environ)
        cfg = self.settings.cfg
        if sim and scenario is not None:
            cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, scenario=scenario))
            self.settings.cfg = cfg
        if sim and inject is not None:  # `sinsd run --sim --inject SPEC` sets [sim] inject
            from sinsd.config import InjectSpec

            try:
                spec = InjectSpec.parse(inject)
            except ValueError as exc:
                raise ConfigError(f"--inject: sim.inject: {exc}") from None
            cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, inject=spec))
            self.settings.cfg = cfg
        self.sim = sim
        try:
            self.keys = Keys(cfg.zenoh.prefix or default_prefix())
        except TransportError as exc:
            raise ConfigError(f"{cfg.source}: zenoh.prefix: {exc}") from None
        # Who may change the daemon, checked before anything is opened.
        self.zenoh_settings, self.control = zenoh_access(cfg, self.keys, environ)
        self._queries = Queries(
            self.settings,
            self.keys,
            self.status,
            self._reset,
            self._restart_navigator,
            self._recalibrate,
        )
        self.sensors: Sensors | SamplerProcess | None = None
        self.transport: DaemonTransport | None = None
        self.pipeline: Pipeline | None = None
        self.publisher: Publisher | None = None
        self.recorder: Any = None
        """``sinsd.record.RecorderSink`` when ``[record] path`` is set."""
        self.ros2: Ros2Sink | None = None
        """ROS 2 messages on rmw_zenoh's keys when ``[ros2] enabled``."""
        self._fatal: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready_sent = False
        self._t_start_ns = time.monotonic_ns()
        self._sched = st.Sched()
        self._mag_timer: asyncio.TimerHandle | None = None
        self._status = st.Status()
        self._t_wake_ns = 0
        self._stall: Any = None
        """``[sim] loop_stall_s`` hook of the inline loop."""
        self.health: Health | None = None

    @property
    def cfg(self):
        return self.settings.cfg

    # -- start-up --

    def start(self) -> None:
        """Open the sensors and the transport (everything before the loop)."""
        cfg = self.cfg
        sensors: Sensors | SamplerProcess
        if cfg.daemon.sampler == "process":
            self.sensors = sensors = SamplerProcess(
                cfg.hardware, cfg.sim if self.sim else None, cfg.daemon
            )
            if self.sim and cfg.sim.ideal_calibration:
                self.settings.use_ideal_calibration(sensors.ideal_calibration)
            self._sched = sensors.sched
        else:
            if self.sim:
                factory: Any = SimFactory(cfg.sim, realtime=True)
                if cfg.sim.ideal_calibration:
                    self.settings.use_ideal_calibration(factory.ideal_calibration)
            else:
                factory = HardwareFactory(cfg.hardware)
            self.sensors = sensors = open_sensors(factory, cfg.hardware)
        cfg = self.cfg
        d = cfg.daemon
        imu_rate = sensors.imu_rate_hz
        decimation = 1 if d.publish_rate_hz == 0 else max(1, round(imu_rate / d.publish_rate_hz))
        if d.publish_rate_hz > imu_rate:
            log.warning(
                "daemon.publish_rate_hz %g exceeds the IMU rate %g Hz: publishing every sample",
                d.publish_rate_hz,
                imu_rate,
            )
        settings = self.zenoh_settings
        session = open_session(settings)
        try:
            self.transport = tp = DaemonTransport(
                session, self.keys, self._on_query, self.control.queryables
            )
        except BaseException:
            session.close()
            raise
        if self.control.mode == "open":
            log.warning(
                "[zenoh] control = 'open': anyone the transport admits may reconfigure, "
                "recalibrate or reset this daemon"
            )
        log.info("control queryables (%s/@cfg): %s", self.keys.prefix, self.control.describe())
        self.publisher = Publisher(
            cfg.navigation.frame,
            pose_put=tp.pose.put,
            imu_put=tp.imu.put if d.publish_imu else None,
            mag_put=tp.mag.put if d.publish_mag else None,
            decimation=decimation,
        )
        sinks: list[Any] = [self.publisher]
        if cfg.ros2.enabled:
            self.ros2 = self._ros2_sink(tp.session, decimation)
            sinks.append(self.ros2)
        if cfg.record.path:
            from sinsd.record import RecorderSink

            self.recorder = RecorderSink(
                cfg.record,
                cfg,
                prefix=self.keys.prefix,
                imu_period_s=1.0 / imu_rate,
                calibration_source=self.settings.calibration_source,
                decimation=decimation,
                noise_var=self._noise_var,
            )
            sinks.append(self.recorder)
        sink = sinks[0] if len(sinks) == 1 else Fanout(*sinks)
        self.pipeline = Pipeline(Navigator(cfg.navigation), sink, imu_period_s=1.0 / imu_rate)
        self.health = Health(
            sensors, self.pipeline, self.publisher, self.settings, self.keys.prefix, self._sched
        )
        self.health.recorder = self.recorder
        nav = self.pipeline.nav
        if nav is not None and nav.params.filter == "eskf":
            if nav.ins.compiled is not None:
                log.info("navigator: the error-state filter's kernels compiled by numba")
            else:
                auto = nav.params.eskf.kernel == "auto"
                why = kernels.compiled()[1] if auto else "kernel = python"
                log.info("navigator: the error-state filter in Python and numpy (%s)", why)
        mag = sensors.mag
        log.info(
            "%s: ADIS16470 at %g Hz, %s; poses at %g Hz under %s; zenoh %s, listen %s, "
            "connect %s; calibration: %s",
            sensors.description,
            imu_rate,
            "no magnetometer"
            if mag is None
            else f"RM3100 at {sensors.mag_rate_hz:.4g} Hz ({'DRDY pin' if mag.drdy else 'polled'})",
            imu_rate / decimation,
            self.keys.prefix,
            settings.mode,
            list(settings.listen),
            list(settings.connect),
            self.settings.calibration_source,
        )

    def close(self) -> None:
        """Stop the magnetometer, release buses and lines, close Zenoh. Idempotent; a
        failure while closing is logged, never raised over the error that led here."""
        try:
            if self.sensors is not None:
                sensors, self.sensors = self.sensors, None
                sensors.close()
        except Exception:
            log.exception("closing the sensors failed")
        finally:
            if self.recorder is not None:
                self.recorder.close()
            if self.ros2 is not None:
                self.ros2.node.close()
            if self.transport is not None:
                self.transport.close()
                self.transport = None

    def _ros2_sink(self, session: Any, decimation: int) -> Ros2Sink:
        from sinsd.record import ros_view
        from sinsd.rosmsg import ImuCdr, MagneticFieldCdr, OdometryCdr
        from sinsd.transport.ros2 import Ros2Node, Topic

        r = self.cfg.ros2
        topics = {
            "imu": Topic(r.imu_topic, ImuCdr.TYPE),
            "odom": Topic(r.odom_topic, OdometryCdr.TYPE),
        }
        if self.sensors is not None and self.sensors.mag is not None:
            topics["mag"] = Topic(r.mag_topic, MagneticFieldCdr.TYPE)
        node = Ros2Node(
            session,
            domain_id=r.domain_id,
            namespace=r.namespace,
            node_name=r.node_name,
            topics=topics,
            attachment_style=r.attachment,
        )
        log.info("ROS 2 (rmw_zenoh, domain %d): %s", r.domain_id, ", ".join(node.keys.values()))
        return Ros2Sink(node, ros_view(self.cfg), decimation=decimation, noise_var=self._noise_var)

    def _noise_var(self) -> tuple[float, float]:
        nav = self.pipeline.nav if self.pipeline is not None else None
        return (0.0, 0.0) if nav is None else nav.sample_noise_var()

    # -- the loop --

    async def main(self, duration_s: float | None = None) -> int:
        """Run until SIGTERM/SIGINT, ``duration_s``, or a fatal error; the exit status."""
        assert self.sensors is not None and self.transport is not None
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._stop = stop = asyncio.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        sensors = self.sensors
        wd = self.notifier.watchdog_period_s
        self._wd_period_ns = round(wd * NS_PER_S) if wd else 0
        self._wd_next_ns = 0
        if isinstance(sensors, SamplerProcess):
            # The sampling process took the real-time settings; this loop keeps the GIL's.
            sys.setswitchinterval(self.cfg.daemon.switch_interval_s)
        else:
            realtime.apply(self.cfg.daemon, self._sched)
        gc.collect()
        gc.freeze()
        self._t_start_ns = time.monotonic_ns()
        # (With the sampling process, the child runs the hook: it is the sampling loop.)
        self._stall = (
            stall_hook(self.cfg.sim if self.sim else None, time.monotonic_ns)
            if isinstance(sensors, Sensors)
            else None
        )
        assert self.health is not None
        self.health.restart(self._t_start_ns)
        fds: list[int] = []
        try:
            if isinstance(sensors, SamplerProcess):
                fds.append(sensors.fileno())
                loop.add_reader(fds[-1], self._on_sampler_readable)
                sensors.go()
            else:
                imu, mag = sensors.imu, sensors.mag
                assert imu.drdy is not None
                fds.append(imu.drdy.fileno())
                loop.add_reader(fds[-1], self._on_imu_readable)
                if mag is not None:
                    if mag.drdy is not None:
                        fds.append(mag.drdy.fileno())
                        loop.add_reader(fds[-1], self._on_mag_readable)
                    self._schedule_mag_poll()
            self.notifier.status("aligning: keep the robot still")
            status_task = asyncio.create_task(self._status_loop())
            try:
                if duration_s is not None:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(stop.wait(), duration_s)
                else:
                    await stop.wait()
            finally:
                status_task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await status_task
        finally:
            for fd in fds:
                loop.remove_reader(fd)
            if self._mag_timer is not None:
                self._mag_timer.cancel()
            self.notifier.stopping("stopping" if self._fatal is None else f"failed: {self._fatal}")
            # Inside the coroutine: Zenoh callbacks must find the loop still open.
            self.close()
        if self._fatal is not None:
            log.error("%s", self._fatal)
            return EXIT_FAILURE
        log.info("stopped")
        return 0

    def request_stop(self) -> None:
        """Make :meth:`main` return as on SIGTERM; callable from any thread."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None:
            with contextlib.suppress(RuntimeError):  # the loop already closed
                loop.call_soon_threadsafe(stop.set)

    def _fail(self, exc: BaseException) -> None:
        if self._fatal is None:
            self._fatal = exc
        if self._stop is not None:
            self._stop.set()

    def _on_imu_readable(self) -> None:
        t_wake = time.monotonic_ns()
        assert self.sensors is not None and self.pipeline is not None
        sensors = self.sensors
        try:
            s = sensors.read_imu()
        except HardwareError as exc:
            # Out of service and re-probed; the status task ends the daemon only after
            # imu_timeout_s without a usable sample.
            self._remove_reader(sensors.imu.drdy)
            sensors.imu_failed(exc)
            log.warning("ADIS16470 out of service, re-probing: %s", exc)
            self._call_at_ns(sensors.imu_retry_ns, self._retry_imu)
            return
        if s is None:
            return  # a spurious wake-up or a dropped burst, counted
        if s.missed and self.pipeline.last_imu_ns >= 0:
            sensors.note_missed(s, self.pipeline.last_imu_ns, self.cfg.daemon.stall_s)
        self._t_wake_ns = t_wake
        if not self._take_imu(s):
            self._remove_reader(sensors.imu.drdy)
            return
        if self._stall is not None:
            self._stall(s)

    def _take_imu(self, s: ImuSample) -> bool:
        """One IMU sample into the pipeline (and the watchdog fed); False if the navigator
        or a publisher failed (the daemon is then ending)."""
        try:
            assert self.publisher is not None and self.pipeline is not None
            self.publisher.t_wake_ns = self._t_wake_ns
            self.pipeline.imu(s)
        except Exception as exc:  # a bug must end the service, not spin in the loop
            self._fail(RuntimeError(f"navigator or publication failed: {exc!r}"))
            log.exception("IMU sample handling failed")
            return False
        t = s.t_ns
        if self._wd_period_ns and t >= self._wd_next_ns:
            self._wd_next_ns = t + self._wd_period_ns
            self.notifier.watchdog()
        return True

    def _take_mag(self, m: MagSample) -> bool:
        """One field sample into the pipeline; False if that failed (the daemon ends)."""
        assert self.pipeline is not None
        try:
            self.pipeline.mag(m)
        except Exception as exc:  # a bug must end the service, not stop the field silently
            self._fail(RuntimeError(f"navigator or publication failed: {exc!r}"))
            log.exception("field sample handling failed")
            return False
        return True

    def _on_sampler_readable(self) -> None:
        """The sampling process's samples that have arrived, in the order it read them."""
        sensors = self.sensors
        assert isinstance(sensors, SamplerProcess)
        self._t_wake_ns = time.monotonic_ns()
        if not sensors.drain(self._sampled_imu, self._sampled_mag):
            # Stopping, the sampling process may end first (systemd signals both).
            stopping = self._stop is not None and self._stop.is_set()
            self._stop_sampler_reader(None if stopping else SamplerError(sensors.ended))

    def _sampled_imu(self, s: ImuSample) -> None:
        if not self._fatal and not self._take_imu(s):
            self._stop_sampler_reader(None)

    def _sampled_mag(self, m: MagSample) -> None:
        if not self._fatal and not self._take_mag(m):
            self._stop_sampler_reader(None)

    def _stop_sampler_reader(self, exc: BaseException | None) -> None:
        sensors = self.sensors
        if self._loop is not None and isinstance(sensors, SamplerProcess):
            with contextlib.suppress(ValueError, OSError):
                self._loop.remove_reader(sensors.fileno())
        if exc is not None:
            self._fail(exc)

    def _call_at_ns(self, t_ns: int, fn: Any) -> None:
        assert self._loop is not None
        self._loop.call_at(t_ns / NS_PER_S, fn)

    def _retry_imu(self) -> None:
        sensors = self.sensors
        if sensors is None or self._loop is None:
            return
        if sensors.restart_imu():
            log.info("ADIS16470 back in service")
            assert sensors.imu.drdy is not None
            self._loop.add_reader(sensors.imu.drdy.fileno(), self._on_imu_readable)
        else:
            self._call_at_ns(sensors.imu_retry_ns, self._retry_imu)

    def _retry_mag(self) -> None:
        sensors = self.sensors
        if sensors is None or sensors.mag is None or self._loop is None:
            return
        if sensors.restart_mag():
            log.info("RM3100 back in service")
            if sensors.mag.drdy is not None:
                self._loop.add_reader(sensors.mag.drdy.fileno(), self._on_mag_readable)
            self._schedule_mag_poll()
        else:
            self._call_at_ns(sensors.mag_retry_ns, self._retry_mag)

    def _remove_reader(self, line: Any) -> None:
        if self._loop is not None and line is not None:
            self._loop.remove_reader(line.fileno())

    def _on_mag_readable(self) -> None:
        self._read_mag(edge=True)

    def _on_mag_timer(self) -> None:
        self._mag_timer = None
        self._read_mag(edge=False)

    def _read_mag(self, *, edge: bool) -> None:
        """The RM3100 on its DRDY edge or at its poll time: the same driver calls as
        ``run_sync``; then the next poll (a fallback check with a DRDY line) is timed."""
        sensors = self.sensors
        if sensors is None or sensors.mag is None:
            return
        mag = sensors.mag
        if sensors.mag_off:
            return
        m = None
        try:
            m = sensors.mag_sample(mag.on_edges() if edge else mag.poll())
        except HardwareError as exc:
            sensors.mag_failed(exc)
        if sensors.mag_off:  # failed, or silent too long
            # Navigation goes on with gyro and accelerometer; the chip is re-probed.
            self._remove_reader(mag.drdy)
            if self._mag_timer is not None:
                self._mag_timer.cancel()
                self._mag_timer = None
            log.warning("RM3100 off, re-probing: %s", sensors.mag_off)
            self._call_at_ns(sensors.mag_retry_ns, self._retry_mag)
            return
        if m is not None and not self._take_mag(m):
            return
        self._schedule_mag_poll()

    def _schedule_mag_poll(self) -> None:
        assert self.sensors is not None and self.sensors.mag is not None and self._loop
        if self._mag_timer is not None:
            self._mag_timer.cancel()
        self._mag_timer = self._loop.call_at(
            self.sensors.mag.next_poll_ns / NS_PER_S, self._on_mag_timer
        )

    # -- status --

    async def _status_loop(self) -> None:
        d = self.cfg.daemon
        timeout_ns = round(d.imu_timeout_s * NS_PER_S)
        while True:
            await asyncio.sleep(d.status_period_s)
            now = time.monotonic_ns()
            assert self.publisher is not None and self.pipeline is not None
            self.publisher.wall_offset_ns = time.time_ns() - now
            self._status = self.status(advance=True)
            assert self.transport is not None
            doc = self._status.to_json()
            self.transport.status.put(doc)
            if self.ros2 is not None:
                self.ros2.wall_offset_ns = self.publisher.wall_offset_ns
            if self.recorder is not None:
                self.recorder.wall_offset_ns = self.publisher.wall_offset_ns
                self.recorder.status(now, doc)
            nav = self.pipeline.nav
            assert nav is not None
            if nav.aligned and not self._ready_sent:
                self._ready_sent = True
                self.notifier.ready(self._status_line())
                log.info("initial alignment done; ready")
            else:
                self.notifier.status(self._status_line())
            last = self.pipeline.last_imu_ns
            since = now - (last if last >= 0 else self._t_start_ns)
            if since > timeout_ns:
                self._fail(DataReadyTimeoutError(Health.silence_reason(self._status, since)))
                return

    def status(self, *, advance: bool = False) -> st.Status:
        """The status now (rates and ratios since the last report; ``advance`` starts a
        new period)."""
        assert self.health is not None
        return self.health.status(advance=advance)

    def _status_line(self) -> str:
        s = self._status
        p99 = "-" if s.latency_us.p99 is None else f"{s.latency_us.p99:.0f}"
        return (
            f"{s.state}: imu {s.rates_hz.imu:.0f} Hz, pose {s.rates_hz.pose:.0f} Hz, "
            f"missed {s.missed_samples}, latency p99 {p99} µs"
        )

    # -- queryables (served on the loop thread, by control.Queries) --

    def _on_query(self, name: str, query: Any) -> None:
        """Zenoh thread: hand the query to the loop."""
        loop = self._loop
        try:
            if loop is None:
                raise RuntimeError("loop not running")
            loop.call_soon_threadsafe(self._queries.serve, name, query)
        except RuntimeError:  # starting up or shutting down
            with contextlib.suppress(Exception):
                reply_error(query, "sinsd is starting or stopping; try again")

    def _reset(self) -> None:
        assert self.pipeline is not None and self.pipeline.nav is not None
        self.pipeline.nav.reset()
        if self.recorder is not None:
            self.recorder.reset()
        log.info("reset requested over zenoh: redoing the initial alignment")

    def _recalibrate(self, cfg: Any) -> None:
        """A calibration set over Zenoh: the running navigator takes it and keeps its
        alignment; the recording and the ROS field messages use it from here on."""
        assert self.pipeline is not None and self.pipeline.nav is not None
        p = cfg.navigation
        self.pipeline.nav.set_calibration(p.mag_hard_iron_uT, p.mag_soft_iron)
        self._calibration_changed(cfg)
        log.info(
            "new magnetometer calibration applied (%s); alignment kept, field reference re-learnt",
            self.settings.calibration_source,
        )

    def _calibration_changed(self, cfg: Any) -> None:
        if self.ros2 is not None:
            p = cfg.navigation
            self.ros2.view.set_calibration(p.mag_hard_iron_uT, p.mag_soft_iron)
        if self.recorder is not None:
            self.recorder.set_calibration(cfg, self.settings.calibration_source)

    def _restart_navigator(self, cfg: Any) -> None:
        assert self.pipeline is not None
        self.pipeline.nav = Navigator(cfg.navigation)
        if self.ros2 is not None:
            p = cfg.navigation
            self.ros2.view.set_calibration(p.mag_hard_iron_uT, p.mag_soft_iron)
        if self.recorder is not None:
            self.recorder.restarted(cfg, self.settings.calibration_source)
        log.info(
            "navigator restarted with new parameters (calibration: %s)",
            self.settings.calibration_source,
        )
