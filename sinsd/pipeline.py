"""The one way from samples to solutions: order, gaps, the navigator, a sink.

The daemon, ``sinsd replay``, ``sinsd simulate`` and the tools all feed samples through a
:class:`Pipeline`. It admits each stream in time order (a duplicate or earlier sample is
counted and dropped), detects IMU time gaps (an interval longer than ``gap_factor``
nominal periods: the sample is marked as following missed input), steps the navigator
(if any) and hands every admitted sample and every solution to its :class:`Sink`.
Field samples may arrive after IMU samples that are newer than them (the RM3100 is
stamped at the middle of its measurement, read after it ends): the navigator applies a
field sample at the first IMU step at or after its time, carried forward by the gyro, and
drops it when older than ``navigation.mag_max_age_s``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

from sinsd.conventions import NS_PER_S
from sinsd.nav.navigator import Navigator
from sinsd.samples import ImuSample, MagSample, NavSolution

__all__ = ["Fanout", "Gap", "NullSink", "Pipeline", "PipelineCounters", "Sink"]


class Sink(Protocol):
    """Where admitted samples and solutions go (publishers, CSV writers, collectors)."""

    def imu(self, s: ImuSample) -> None: ...
    def mag(self, s: MagSample) -> None: ...
    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        """``sol`` is the navigator's own instance, overwritten at the next step."""


class NullSink:
    """A sink that keeps nothing."""

    def imu(self, s: ImuSample) -> None:
        pass

    def mag(self, s: MagSample) -> None:
        pass

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        pass


class Fanout:
    """One sink made of several, each given everything in the order listed."""

    def __init__(self, *sinks: Sink) -> None:
        self.sinks = sinks

    def imu(self, s: ImuSample) -> None:
        for k in self.sinks:
            k.imu(s)

    def mag(self, s: MagSample) -> None:
        for k in self.sinks:
            k.mag(s)

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        for k in self.sinks:
            k.solution(sol, s)


@dataclass(frozen=True, slots=True)
class Gap:
    """An IMU interval longer than ``gap_factor`` nominal periods."""

    t_ns: int
    """Time of the sample after the gap."""
    length_s: float


@dataclass(slots=True)
class PipelineCounters:
    """Every sample the pipeline saw, and why it dropped any."""

    imu_in: int = 0
    imu_duplicate: int = 0
    imu_out_of_order: int = 0
    mag_in: int = 0
    mag_duplicate: int = 0
    mag_out_of_order: int = 0
    time_gaps: int = 0
    longest_gap_s: float = 0.0
    mag_sigma_sum_ns: int = 0
    mag_sigma_max_ns: int = 0

    @property
    def imu_admitted(self) -> int:
        return self.imu_in - self.imu_duplicate - self.imu_out_of_order

    @property
    def mag_admitted(self) -> int:
        return self.mag_in - self.mag_duplicate - self.mag_out_of_order


_LEARN_INTERVALS = 32
"""IMU intervals whose median is the nominal period when none is given."""
GAPS_KEPT = 1000
"""Gaps listed in :attr:`Pipeline.gaps` (all are counted)."""


class Pipeline:
    """Samples in time order per stream → navigator → sink.

    ``imu_period_s`` is the nominal IMU period (the configured rate); None learns it as
    the median of the first intervals (replay of a file of unknown rate).
    """

    def __init__(
        self,
        nav: Navigator | None,
        sink: Sink | None = None,
        *,
        imu_period_s: float | None = None,
        gap_factor: float = 3.0,
    ) -> None:
        if imu_period_s is not None and not imu_period_s > 0:
            raise ValueError(f"imu_period_s must be > 0, got {imu_period_s!r}")
        if not gap_factor > 1:
            raise ValueError(f"gap_factor must be > 1, got {gap_factor!r}")
        self.nav = nav
        self.sink: Sink = sink if sink is not None else NullSink()
        self.counters = PipelineCounters()
        self.gaps: list[Gap] = []
        self._gap_factor = gap_factor
        self._period_ns = 0 if imu_period_s is None else round(imu_period_s * NS_PER_S)
        self._learning: list[int] = []
        self.last_imu_ns = -1
        self.last_mag_ns = -1

    @property
    def imu_period_s(self) -> float | None:
        """The nominal IMU period in use, s (None while it is still being learnt)."""
        return self._period_ns / NS_PER_S if self._period_ns else None

    def imu(self, s: ImuSample) -> NavSolution | None:
        """One IMU sample: the solution at its time, or None (dropped, or no navigator)."""
        c = self.counters
        c.imu_in += 1
        last = self.last_imu_ns
        if s.t_ns <= last:
            if s.t_ns == last:
                c.imu_duplicate += 1
            else:
                c.imu_out_of_order += 1
            return None
        self.last_imu_ns = s.t_ns
        if last >= 0:
            s = self._check_gap(s, s.t_ns - last)
        self.sink.imu(s)
        if self.nav is None:
            return None
        sol = self.nav.step_imu(s)
        self.sink.solution(sol, s)
        return sol

    def _check_gap(self, s: ImuSample, dt_ns: int) -> ImuSample:
        period = self._period_ns
        if not period:
            learning = self._learning
            learning.append(dt_ns)
            if len(learning) < _LEARN_INTERVALS:
                return s
            self._period_ns = period = sorted(learning)[len(learning) // 2]
            learning.clear()
        if dt_ns <= self._gap_factor * period:
            return s
        c = self.counters
        c.time_gaps += 1
        length_s = dt_ns / NS_PER_S
        c.longest_gap_s = max(c.longest_gap_s, length_s)
        if len(self.gaps) < GAPS_KEPT:
            self.gaps.append(Gap(s.t_ns, length_s))
        if s.missed == 0:
            s = dataclasses.replace(s, missed=max(round(dt_ns / period) - 1, 1))
        return s

    def mag(self, s: MagSample) -> None:
        """One field sample (stamped at the middle of its measurement)."""
        c = self.counters
        c.mag_in += 1
        last = self.last_mag_ns
        if s.t_ns <= last:
            if s.t_ns == last:
                c.mag_duplicate += 1
            else:
                c.mag_out_of_order += 1
            return
        self.last_mag_ns = s.t_ns
        c.mag_sigma_sum_ns += s.t_sigma_ns
        if s.t_sigma_ns > c.mag_sigma_max_ns:
            c.mag_sigma_max_ns = s.t_sigma_ns
        self.sink.mag(s)
        if self.nav is not None:
            self.nav.push_mag(s)

    def feed(self, samples: Iterable[ImuSample | MagSample]) -> None:
        """Every sample of a recording, in its order."""
        for s in samples:
            if isinstance(s, ImuSample):
                self.imu(s)
            else:
                self.mag(s)
