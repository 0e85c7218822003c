"""The daemon's health: every counter gathered into one :class:`~sinsd.transport.status.Status`.

Counters live where they are counted (the drivers, the magnetometer's timing, the
sensors, the pipeline, the navigator, the publisher); this is the one place that reads
them all. Rates and ratios are over the period since the previous report.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any

from sinsd.conventions import NS_PER_S
from sinsd.daemon.control import Settings
from sinsd.daemon.factory import Sensors
from sinsd.daemon.publish import Publisher
from sinsd.pipeline import Pipeline
from sinsd.transport import status as st

__all__ = ["Health"]


class Health:
    """Builds the status of a running daemon from its parts."""

    def __init__(
        self,
        sensors: Sensors,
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

    def restart(self, t_start_ns: int) -> None:
        """The loop starts now: uptime and the first period count from here."""
        self._t_start_ns = t_start_ns
        self._prev = self._snapshot()

    @staticmethod
    def silence_reason(status: st.Status, since_ns: int) -> str:
        """Why no IMU sample came, as far as the counters tell."""
        s = status.imu
        what = f"no IMU sample for {since_ns / NS_PER_S:.1f} s"
        if s.corrupt:
            return f"{what}: {s.corrupt} bursts failed their checksum (check SPI wiring and speed)"
        if s.bus_errors:
            return f"{what}: {s.bus_errors} SPI transfers failed"
        return f"{what}: check the ADIS16470's DR wiring and power"

    def _snapshot(self) -> dict[str, Any]:
        p, pub = self.pipeline, self.publisher
        assert p is not None and pub is not None and p.nav is not None
        c = p.nav.counters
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
        }

    def status(self, *, advance: bool = False) -> st.Status:
        """The status (rates and ratios since the last report; ``advance`` starts a new
        period)."""
        cur = self._snapshot()
        prev = self._prev or {k: 0 for k in cur} | {"t_ns": self._t_start_ns}
        if advance:
            self._prev = cur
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
            )
        params = nav.params
        threads = {"loop": threading.get_native_id()}
        world_thread = getattr(sensors.factory, "world_thread_id", None)
        if world_thread:
            threads["sim_world"] = world_thread
        return st.Status(
            t_ns=cur["t_ns"],
            wall_ns=cur["t_ns"] + pub.wall_offset_ns,
            uptime_s=round((cur["t_ns"] - self._t_start_ns) / NS_PER_S, 3),
            state="running" if nav.aligned else "aligning",
            aligned=nav.aligned,
            flags=int(nav.solution.flags),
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
                diag_errors=ds.diag_errors,
                counter_restarts=ds.counter_restarts,
                spurious_wakeups=sensors.counters.spurious_wakeups,
                duplicate=pc.imu_duplicate,
                out_of_order=pc.imu_out_of_order,
                time_gaps=pc.time_gaps,
                longest_gap_s=pc.longest_gap_s,
            ),
            mag=mag_health,
            navigator=dataclasses.asdict(nav.counters),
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
            sched=dataclasses.replace(self.sched),
            threads=threads,
        )
