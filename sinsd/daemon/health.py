"""The daemon's health: every counter gathered into one :class:`~sinsd.transport.status.Status`.

Counters live where they are counted (the drivers, the magnetometer's timing, the
sensors, the pipeline, the navigator, the publisher); this is the one place that reads
them all. Rates and ratios are over the period since the previous report.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Any

from sinsd.conventions import NS_PER_S
from sinsd.daemon.control import Settings
from sinsd.daemon.publish import Publisher
from sinsd.daemon.sensors import Sensors
from sinsd.pipeline import Pipeline
from sinsd.samples import NavFlags
from sinsd.transport import status as st

if TYPE_CHECKING:
    from sinsd.daemon.sampler import SamplerProcess

__all__ = ["Health"]


class Health:
    """Builds the status of a running daemon from its parts."""

    def __init__(
        self,
        sensors: Sensors | SamplerProcess,
        pipeline: Pipeline,
        publisher: Publisher,
        settings: Settings,
        prefix: str,
        sched: st.Sched,
    ) -> None:
        self.sensors = sensors
        self.pipeline = pipeline
        self.publisher = publisher
        self.settings = settings
        self.prefix = prefix
        self.sched = sched
        self._t_start_ns = time.monotonic_ns()
        self._prev: dict[str, Any] = {}
        self.recorder: Any = None
        """The daemon's ``sinsd.record.RecorderSink``, if it records itself."""
        self._history: deque[dict[str, Any]] = deque(maxlen=64)
        """Snapshots at each report, for the sliding windows (10 s at periods ≥ 0.16 s)."""

    def restart(self, t_start_ns: int) -> None:
        """The loop starts now: uptime and the first period count from here."""
        self._t_start_ns = t_start_ns
        self._prev = self._snapshot()
        self._history.clear()
        self._history.append(self._prev)

    @staticmethod
    def silence_reason(status: st.Status, since_ns: int) -> str:
        """Why no IMU sample came, as far as the counters tell."""
        s = status.imu
        what = f"no IMU sample for {since_ns / NS_PER_S:.1f} s"
        if s.off:
            return f"{what}: the ADIS16470 is out of service ({s.off})"
        if s.corrupt:
            return f"{what}: {s.corrupt} bursts failed their checksum (check SPI wiring and speed)"
        if s.bus_errors:
            return f"{what}: {s.bus_errors} SPI transfers failed"
        return f"{what}: check the ADIS16470's DR wiring and power"

    def _snapshot(self) -> dict[str, Any]:
        p, pub, sensors = self.pipeline, self.publisher, self.sensors
        assert p is not None and pub is not None and p.nav is not None
        c = p.nav.counters
        ds, sc = sensors.imu.stats, sensors.counters
        mag = sensors.mag
        return {
            "t_ns": time.monotonic_ns(),
            "imu": p.counters.imu_in,
            "mag": p.counters.mag_in,
            "pose": pub.counters.pose,
            "steps": c.imu_steps,
            "acc_rejected": c.acc_rejected,
            "mag_applied": c.mag_applied,
            "mag_rejected": c.mag_rejected,
            "mag_stale": c.mag_stale,
            "latency_count": pub.latency_count,
            "imu_missed": ds.missed_samples,
            "imu_corrupt": ds.corrupt_bursts,
            "imu_bus_errors": ds.bus_errors,
            "imu_failures": sc.imu_failures,
            "mag_bus_errors": 0 if mag is None else mag.stats.bus_errors,
            "mag_failures": sc.mag_failures,
            "mag_out_of_range": 0 if mag is None else mag.stats.out_of_range,
            "time_gaps": p.counters.time_gaps,
            "loop_stalls": sc.loop_stalls,
        }

    def _window(self, cur: dict[str, Any], span_s: float) -> st.Window:
        """Differences over the stored snapshot nearest ``span_s`` before ``cur``."""
        target = cur["t_ns"] - round(span_s * NS_PER_S)
        base = min(self._history, key=lambda h: abs(h["t_ns"] - target), default=cur)
        dt_s = (cur["t_ns"] - base["t_ns"]) / NS_PER_S
        if dt_s <= 0:
            return st.Window()

        def d(k: str) -> int:
            return cur[k] - base[k]

        def ratio(num: str, den: str) -> float | None:
            return None if d(den) <= 0 else round(d(num) / d(den), 4)

        return st.Window(
            span_s=round(dt_s, 3),
            imu_hz=round(d("imu") / dt_s, 2),
            mag_hz=round(d("mag") / dt_s, 2),
            pose_hz=round(d("pose") / dt_s, 2),
            imu_missed=d("imu_missed"),
            imu_corrupt=d("imu_corrupt"),
            imu_bus_errors=d("imu_bus_errors"),
            imu_failures=d("imu_failures"),
            mag_bus_errors=d("mag_bus_errors"),
            mag_failures=d("mag_failures"),
            mag_out_of_range=d("mag_out_of_range"),
            time_gaps=d("time_gaps"),
            loop_stalls=d("loop_stalls"),
            acc_rejected=ratio("acc_rejected", "steps"),
            mag_rejected=ratio("mag_rejected", "mag"),
        )

    def _reasons(self, w1: st.Window, w10: st.Window, flags: int) -> list[str]:
        """What is wrong now, worst first."""
        sensors = self.sensors
        out = []
        if sensors.imu_off:
            out.append(f"IMU out of service ({sensors.imu_off})")
        elif w1.span_s and w1.imu_hz < 0.9 * sensors.imu_rate_hz:
            out.append(f"IMU rate {w1.imu_hz:.0f} Hz of {sensors.imu_rate_hz:g}")
        if w10.imu_corrupt:
            out.append(f"{w10.imu_corrupt} IMU bursts failed their checksum in 10 s")
        if w10.loop_stalls:
            out.append(
                f"sampling loop fell behind {w10.loop_stalls} times in 10 s (longest stall "
                f"{sensors.counters.longest_stall_s:.2f} s since start)"
            )
        if w10.time_gaps:
            out.append(f"{w10.time_gaps} IMU input gaps in 10 s")
        if sensors.mag is not None:
            nominal = sensors.mag_rate_hz or 0.0
            if sensors.mag_off:
                out.append(f"magnetometer off ({sensors.mag_off})")
            elif w10.mag_out_of_range:
                out.append(
                    f"magnetometer saturated (beyond ±800 µT): {w10.mag_out_of_range} "
                    "readings in 10 s"
                )
            elif w1.span_s and w1.mag_hz < 0.5 * nominal:
                out.append(f"magnetometer rate {w1.mag_hz:.0f} Hz of {nominal:.0f}")
        if flags & int(NavFlags.DR_INVALID):
            out.append("position invalid since an input gap (until the next rest)")
        return out

    def status(self, *, advance: bool = False) -> st.Status:
        """The status (rates and ratios since the last report; ``advance`` starts a new
        period)."""
        cur = self._snapshot()
        prev = self._prev or {k: 0 for k in cur} | {"t_ns": self._t_start_ns}
        w1, w10 = self._window(cur, 1.0), self._window(cur, 10.0)
        if advance:
            self._prev = cur
            self._history.append(cur)
        sensors, p, pub = self.sensors, self.pipeline, self.publisher
        assert sensors is not None and p is not None and pub is not None and p.nav is not None
        ds = sensors.imu.stats
        nav, pc = p.nav, p.counters
        dt_s = max((cur["t_ns"] - prev["t_ns"]) / NS_PER_S, 1e-9)

        def rate(k: str) -> float:
            return round((cur[k] - prev[k]) / dt_s, 2)

        def ratio(num: str, den: str) -> float | None:
            d = cur[den] - prev[den]
            return None if d <= 0 else round((cur[num] - prev[num]) / d, 4)

        mag = sensors.mag
        mag_health = None
        if mag is not None:
            n_mag = pc.mag_admitted
            mag_health = st.MagHealth(
                mode="drdy" if mag.drdy is not None else "polled",
                samples=pc.mag_in,
                polls=mag.timing.polls,
                early_windows=mag.timing.early_windows,
                bus_errors=mag.stats.bus_errors,
                lost_edges=mag.stats.lost_edges,
                duplicate=pc.mag_duplicate,
                out_of_order=pc.mag_out_of_order,
                t_sigma_us_mean=round(pc.mag_sigma_sum_ns / n_mag / 1e3, 1) if n_mag else None,
                t_sigma_us_max=round(pc.mag_sigma_max_ns / 1e3, 1),
                failures=sensors.counters.mag_failures,
                restarts=sensors.counters.mag_restarts,
                off=sensors.mag_off,
                out_of_range=mag.stats.out_of_range,
            )
        params = nav.params
        flags = int(nav.solution.flags)
        reasons = self._reasons(w1, w10, flags)
        recording = None
        rec = self.recorder
        if rec is not None:
            recording = st.Recording(
                file=str(rec.files[-1]) if rec.files else "",
                files=len(rec.files),
                bytes=rec.size_bytes,
                failed=rec.failed,
            )
            if rec.failed:
                reasons.append(f"recording stopped: {rec.failed}")
        if pc.imu_in == 0:
            state = "starting"
        elif not nav.aligned:
            state = "aligning"
        else:
            state = "degraded" if reasons else "running"
        threads = {"loop": threading.get_native_id()}
        threads.update(sensors.threads())
        return st.Status(
            t_ns=cur["t_ns"],
            wall_ns=cur["t_ns"] + pub.wall_offset_ns,
            uptime_s=round((cur["t_ns"] - self._t_start_ns) / NS_PER_S, 3),
            state=state,
            reasons=reasons,
            window_1s=w1,
            window_10s=w10,
            aligned=nav.aligned,
            flags=flags,
            frame=params.frame,
            prefix=self.prefix,
            sensors=sensors.description,
            rates_hz=st.Rates(
                imu=rate("imu"),
                mag=rate("mag"),
                pose=rate("pose"),
                imu_nominal=sensors.imu_rate_hz,
                mag_nominal=sensors.mag_rate_hz,
            ),
            missed_samples=ds.missed_samples,
            imu=st.ImuHealth(
                samples=ds.samples,
                missed=ds.missed_samples,
                corrupt=ds.corrupt_bursts,
                stale=ds.stale_samples,
                bus_errors=ds.bus_errors,
                lost_edges=ds.lost_edges,
                unmatched_edges=ds.unmatched_edges,
                skipped_edges=ds.skipped_edges,
                diag_errors=ds.diag_errors,
                counter_restarts=ds.counter_restarts,
                spurious_wakeups=sensors.counters.spurious_wakeups,
                failures=sensors.counters.imu_failures,
                restarts=sensors.counters.imu_restarts,
                off=sensors.imu_off,
                loop_stalls=sensors.counters.loop_stalls,
                longest_stall_s=round(sensors.counters.longest_stall_s, 3),
                duplicate=pc.imu_duplicate,
                out_of_order=pc.imu_out_of_order,
                time_gaps=pc.time_gaps,
                longest_gap_s=pc.longest_gap_s,
            ),
            mag=mag_health,
            navigator=nav.counter_values(),
            gating=st.Gating(
                acc_rejected=ratio("acc_rejected", "steps"),
                mag_applied=ratio("mag_applied", "mag"),
                mag_rejected=ratio("mag_rejected", "mag"),
                mag_stale=ratio("mag_stale", "mag"),
            ),
            latency_us=pub.latency(prev["latency_count"], pub.latency_ns),
            processing_us=pub.latency(prev["latency_count"], pub.processing_ns),
            published=st.Published(
                pose=pub.counters.pose,
                imu=pub.counters.imu,
                mag=pub.counters.mag,
                pose_decimation=pub.decimation,
            ),
            calibration=st.Calibration(
                source=self.settings.calibration_source,
                hard_iron_uT=[float(x) for x in params.mag_hard_iron_uT],
                soft_iron=[[float(x) for x in row] for row in params.mag_soft_iron],
            ),
            recording=recording,
            sched=dataclasses.replace(self.sched),
            threads=threads,
        )
