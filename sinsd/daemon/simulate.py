"""``sinsd simulate``: a simulated world read through the real drivers into a sensor CSV.

The same bring-up (:func:`~sinsd.daemon.factory.open_sensors`) and sampling
(:func:`~sinsd.daemon.factory.run_sync`) as the daemon, on the world's simulated clock, so
the recorded samples are stamped as ``sinsd run --sim`` stamps them.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, TextIO

from sinsd.config import HardwareConfig, SimConfig
from sinsd.conventions import NS_PER_S
from sinsd.daemon.factory import SimFactory, open_sensors
from sinsd.daemon.sensors import run_sync
from sinsd.pipeline import Pipeline, PipelineCounters
from sinsd.recording import SensorCsvSink, TruthCsvWriter
from sinsd.samples import ImuSample

__all__ = ["SimulateSummary", "simulate_to_csv"]


@dataclass(frozen=True, slots=True)
class SimulateSummary:
    """What a simulate run produced."""

    imu_rows: int
    mag_rows: int
    rows: int
    """CSV rows (an IMU and a magnetometer sample at the same time share one)."""
    counters: PipelineCounters
    imu_missed: int
    """Samples the ADIS16470 produced that were never read (DATA_CNTR gaps)."""
    imu_corrupt: int
    imu_lost_edges: int
    imu_rate_hz: float
    mag_rate_hz: float | None
    elapsed_s: float
    """Wall time of the run."""
    sim_s: float
    """Simulated time covered by the samples."""


def simulate_to_csv(
    scenario: str,
    duration_s: float,
    out: TextIO,
    truth: TextIO | None = None,
    *,
    seed: int = 0,
    imu_rate_hz: float = 200.0,
    mag_rate_hz: float | None = 100.0,
    imu_low_words: bool = False,
    mag_drdy_line: bool = False,
    hardware: HardwareConfig | None = None,
    **world_kwargs: Any,
) -> SimulateSummary:
    """Run a scenario on the simulated clock through the drivers into a sensor CSV.

    Rows cover the scenario from the end of the chips' bring-up to ``duration_s``; the
    truth rows (if ``truth`` is given) are at the IMU samples' times. ``mag_rate_hz`` None
    leaves the magnetometer out; ``world_kwargs`` go to the world (error models, ...).
    """
    t_wall = time.perf_counter()
    hw = dataclasses.replace(
        hardware or HardwareConfig(),
        imu_rate_hz=imu_rate_hz,
        mag_enabled=mag_rate_hz is not None,
        **({"mag_rate_hz": mag_rate_hz} if mag_rate_hz is not None else {}),
    )
    sim = SimConfig(scenario=scenario, duration_s=duration_s, seed=seed)
    factory = SimFactory(sim, realtime=False, mag_drdy_line=mag_drdy_line, **world_kwargs)
    world = factory.world
    imu_t: list[int] = []
    truth_writer = TruthCsvWriter(truth) if truth is not None else None

    def write_truth() -> None:
        if truth_writer is not None and imu_t:
            tr = world.truth_at(imu_t)
            truth_writer.write_rows(imu_t, tr.q_nb, tr.p_n_m, tr.v_n_m_s)
        imu_t.clear()

    def on_imu(s: ImuSample) -> None:
        imu_t.append(s.t_ns)
        if len(imu_t) >= 4096:
            write_truth()

    with open_sensors(factory, hw, imu_low_words=imu_low_words) as sensors:
        mag = sensors.mag
        # Field samples are stamped up to a conversion and a period before they are read.
        hold_ns = 10_000_000 + (
            0 if mag is None else mag.conversion_time_ns + round(NS_PER_S / mag.rate_hz)
        )
        sink = SensorCsvSink(out, hold_ns)
        pipeline = Pipeline(None, sink, imu_period_s=1.0 / sensors.imu_rate_hz)
        run_sync(sensors, pipeline, world.end_ns, on_imu=on_imu)
        sink.close()
        write_truth()
        st = sensors.imu.stats
        imu_rate, mag_rate = sensors.imu_rate_hz, sensors.mag_rate_hz
    c = pipeline.counters
    first, last = sink.first_t_ns, sink.last_t_ns
    return SimulateSummary(
        imu_rows=c.imu_admitted,
        mag_rows=c.mag_admitted,
        rows=sink.rows,
        counters=c,
        imu_missed=st.missed_samples,
        imu_corrupt=st.corrupt_bursts,
        imu_lost_edges=st.lost_edges,
        imu_rate_hz=imu_rate,
        mag_rate_hz=mag_rate,
        elapsed_s=time.perf_counter() - t_wall,
        sim_s=0.0 if first is None else (last - first) / NS_PER_S,
    )
