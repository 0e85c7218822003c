"""The daemon's pipeline sink: samples and poses packed and put on Zenoh, latency measured.

Packs into the encoders' preallocated buffers (``struct.pack_into``) and creates no numpy
arrays per sample; Zenoh copies the buffer.
"""

from __future__ import annotations

import array
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from sinsd.rosmsg import RosView
from sinsd.samples import ImuSample, MagSample, NavFlags, NavSolution
from sinsd.transport import wire
from sinsd.transport.ros2 import Ros2Node
from sinsd.transport.status import Latency

__all__ = ["LATENCY_RING", "PublishCounters", "Publisher", "Ros2Sink"]

LATENCY_RING: Final = 8192
"""Latency samples kept between two status reports (4 s at 2 kHz)."""

Put = Callable[[bytearray], Any]


@dataclass(slots=True)
class PublishCounters:
    pose: int = 0
    imu: int = 0
    mag: int = 0


class Publisher:
    """A :class:`sinsd.pipeline.Sink` putting records on Zenoh.

    ``pose_put`` / ``imu_put`` / ``mag_put`` take the encoder's shared buffer; None leaves
    that stream out. One pose in ``decimation`` IMU steps is published. ``clock_ns``
    (CLOCK_MONOTONIC) measures edge-to-publication latency; ``t_wake_ns`` is set by the
    loop when it wakes for an edge, for the processing time.
    """

    def __init__(
        self,
        frame: str,
        *,
        pose_put: Put | None,
        imu_put: Put | None = None,
        mag_put: Put | None = None,
        decimation: int = 1,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if decimation < 1:
            raise ValueError(f"decimation must be >= 1, got {decimation}")
        self.counters = PublishCounters()
        self.decimation = decimation
        self.wall_offset_ns = time.time_ns() - time.monotonic_ns()
        """CLOCK_REALTIME − CLOCK_MONOTONIC, refreshed by the status task."""
        self.t_wake_ns = 0
        self._pose = wire.PoseEncoder(frame)
        self._imu = wire.ImuEncoder()
        self._mag = wire.MagEncoder()
        self._pose_put = pose_put
        self._imu_put = imu_put
        self._mag_put = mag_put
        self._countdown = 0
        self._clock_ns = clock_ns
        self.latency_ns = array.array("q", bytes(8 * LATENCY_RING))
        """Data-ready edge to publication, ns (a ring)."""
        self.processing_ns = array.array("q", bytes(8 * LATENCY_RING))
        """Wake-up on the edge to publication, ns (a ring; 0 when no wake time was given)."""
        self.latency_count = 0
        """Latencies recorded so far; the newest is at ``(latency_count - 1) % ring``."""

    def imu(self, s: ImuSample) -> None:
        if self._imu_put is not None:
            wall_ns = s.t_ns + self.wall_offset_ns
            self._imu_put(
                self._imu.pack(s.t_ns, wall_ns, s.omega_s_rad_s, s.f_s_m_s2, s.temp_c, s.missed)
            )
            self.counters.imu += 1

    def mag(self, s: MagSample) -> None:
        if self._mag_put is not None:
            wall_ns = s.t_ns + self.wall_offset_ns
            self._mag_put(self._mag.pack(s.t_ns, wall_ns, s.mag_s_uT, s.t_sigma_ns))
            self.counters.mag += 1

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        if self._countdown == 0:
            self._countdown = self.decimation
            if self._pose_put is not None:
                self._pose_put(self._pose.pack(sol, s.t_ns + self.wall_offset_ns))
                self.counters.pose += 1
        self._countdown -= 1
        n = self.latency_count
        i = n % LATENCY_RING
        now = self._clock_ns()
        self.latency_ns[i] = now - s.t_ns
        self.processing_ns[i] = now - self.t_wake_ns if self.t_wake_ns else 0
        self.latency_count = n + 1

    @property
    def pose_seq(self) -> int:
        """Sequence number the next pose will carry."""
        return self._pose.seq

    def latency(self, since_count: int, ring: array.array) -> Latency:
        """Percentiles (µs) of the ring entries recorded after ``since_count``."""
        n = min(self.latency_count - since_count, LATENCY_RING)
        if n <= 0:
            return Latency()
        end = self.latency_count % LATENCY_RING
        vals = sorted(ring[end - n : end] if n <= end else ring[end - n :] + ring[:end])
        return Latency(
            p50=vals[n // 2] / 1e3,
            p99=vals[min(n - 1, (99 * n) // 100)] / 1e3,
            max=vals[-1] / 1e3,
            n=n,
        )


class Ros2Sink:
    """A :class:`sinsd.pipeline.Sink` publishing ``sensor_msgs/Imu`` and
    ``nav_msgs/Odometry`` with every published pose (one in ``decimation`` IMU steps) and
    ``sensor_msgs/MagneticField`` with every field sample, on rmw_zenoh's keys.

    ``noise_var`` gives the navigator's per-sample noise for the IMU message's
    covariances; ``wall_offset_ns`` (CLOCK_REALTIME − CLOCK_MONOTONIC) is refreshed by the
    status task, as the publisher's.
    """

    def __init__(
        self,
        node: Ros2Node,
        view: RosView,
        *,
        decimation: int = 1,
        noise_var: Callable[[], tuple[float, float]] = lambda: (0.0, 0.0),
    ) -> None:
        self.node = node
        self.view = view
        self.wall_offset_ns = time.time_ns() - time.monotonic_ns()
        self._decimation = max(1, decimation)
        self._countdown = 0
        self._noise_var = noise_var

    def imu(self, s: ImuSample) -> None:
        pass  # goes out with its solution, which gives the orientation

    def mag(self, s: MagSample) -> None:
        wall_ns = s.t_ns + self.wall_offset_ns
        self.node.put("mag", self.view.magnetic_field(wall_ns, s.mag_s_uT), wall_ns)

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        if self._countdown:
            self._countdown -= 1
            return
        self._countdown = self._decimation - 1
        wall_ns = s.t_ns + self.wall_offset_ns
        view, put = self.view, self.node.put
        q, var, w = sol.q_nb, sol.att_var_rad2, sol.omega_b_rad_s
        aligned = bool(sol.flags & NavFlags.ALIGNED)
        noise = self._noise_var()
        put("imu", view.imu(wall_ns, q, var, aligned, w, s.f_s_m_s2, noise), wall_ns)
        odom = view.odometry(wall_ns, q, sol.p_n_m, sol.v_n_m_s, w, var, sol.p_var_m2)
        put("odom", odom, wall_ns)
