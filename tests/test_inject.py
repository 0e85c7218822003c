"""Fault injection by the simulated world (``[sim] inject``, ``sinsd run --sim --inject``).

The spec's parser and its errors; that nothing is injected during bring-up and every time
counts from the first IMU burst; determinism on the simulated clock; and, for each kind,
its effect on the drivers' and the pipeline's counters, held against what the world
says it injected (``World.injected``).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from sinsd import cli, config
from sinsd.config import ConfigError, HardwareConfig, InjectSpec, SimConfig
from sinsd.daemon.factory import SimFactory, open_sensors, run_sync
from sinsd.hw.bus import BusError
from sinsd.pipeline import Pipeline
from sinsd.samples import ImuSample, MagSample, NavSolution
from sinsd.sim.world import COUNTER_JUMP_SAMPLES, MAG_DISTURBANCE_UT, Injected, World

NS = 1_000_000_000

# -- the spec ---------------------------------------------------------------------------------


def test_spec_parses_every_kind_and_prints_back_canonically() -> None:
    text = (
        " checksum=0.01, counter_jump=1e-3,drdy_miss=0.001,drdy_drop=2e-4,imu_spi_error=0.5,"
        "mag_spi_error=1,mag_spi_burst=3,imu_dead=30+2,imu_dead=1e+2+0.5,mag_dead=5 + 1,"
        "mag_disturbance=60+10,time_jump=12.5,time_jump=0,seed=7"
    )
    spec = InjectSpec.parse(text)
    assert spec == InjectSpec(
        checksum=0.01,
        counter_jump=0.001,
        drdy_miss=0.001,
        drdy_drop=0.0002,
        imu_spi_error=0.5,
        mag_spi_error=1.0,
        mag_spi_burst=3,
        imu_dead=((30.0, 2.0), (100.0, 0.5)),
        mag_dead=((5.0, 1.0),),
        mag_disturbance=((60.0, 10.0),),
        time_jump=(12.5, 0.0),
        seed=7,
    )
    assert InjectSpec.parse(str(spec)) == spec
    assert str(spec).startswith("checksum=0.01,counter_jump=0.001,")
    assert str(InjectSpec.parse("drdy_miss=0.001")) == "drdy_miss=0.001"  # defaults left out
    assert spec and InjectSpec.parse("checksum=0.1")
    assert not InjectSpec.parse("seed=3") and not InjectSpec()  # injects nothing


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("chksum=0.1", "unknown fault 'chksum'; did you mean 'checksum'?"),
        ("xyz=1", "unknown fault 'xyz'; known: checksum, counter_jump, drdy_miss"),
        ("checksum", r"checksum: needs a value \(checksum=...\)"),
        ("checksum=", r"checksum: needs a value"),
        ("checksum=1.5", r"checksum: expected a probability in \[0, 1\], got '1.5'"),
        ("drdy_miss=-0.1", r"drdy_miss: expected a probability in \[0, 1\]"),
        ("checksum=nan", r"checksum: expected a probability in \[0, 1\], got 'nan'"),
        ("checksum=1%", r"checksum: expected a probability"),
        ("checksum=0.1,checksum=0.2", "checksum: given twice"),
        ("imu_dead=30", r"imu_dead: expected START\+DURATION in s \(e.g. 30\+2\), got '30'"),
        ("mag_dead=5+0", r"mag_dead: needs START ≥ 0 and DURATION > 0, got '5\+0'"),
        ("mag_disturbance=-1+2", "mag_disturbance: needs START ≥ 0"),
        ("time_jump=-3", "time_jump: the time must be ≥ 0"),
        ("time_jump=3+1", "time_jump: expected a time in s"),
        ("mag_spi_burst=0", "mag_spi_burst: expected an integer ≥ 1, got '0'"),
        ("seed=1.5", "seed: expected an integer ≥ 0, got '1.5'"),
        ("checksum=0.1,,drdy_miss=0.1", "empty item in"),
    ],
)
def test_bad_specs_are_refused_naming_the_item(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        InjectSpec.parse(text)


def test_a_bad_spec_in_the_configuration_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"^f.toml: sim.inject: unknown fault 'chksum'"):
        config.from_mapping({"sim": {"inject": "chksum=0.1"}}, "f.toml")
    with pytest.raises(ConfigError, match=r"^f.toml: sim.inject: expected a string"):
        config.from_mapping({"sim": {"inject": 0.1}}, "f.toml")
    cfg = config.from_mapping({"sim": {"inject": "checksum=0.5,imu_dead=1+2"}}, "f.toml")
    assert cfg.sim.inject == InjectSpec(checksum=0.5, imu_dead=((1.0, 2.0),))
    assert config.to_document(cfg)["sim"]["inject"] == "checksum=0.5,imu_dead=1+2"
    assert config.from_mapping({"sim": {"inject": ""}}).sim.inject is None
    assert config.load(None).sim.inject is None  # the default injects nothing


def test_run_passes_inject_to_the_daemon(monkeypatch: pytest.MonkeyPatch) -> None:
    import sinsd.daemon

    seen = {}
    monkeypatch.setattr(sinsd.daemon, "run", lambda *a, **kw: seen.update(kw) or 0)
    assert cli.main(["run", "--sim", "static", "--inject", "checksum=0.01"]) == 0
    assert seen["inject"] == "checksum=0.01" and seen["scenario"] == "static"
    assert cli.main(["run", "--sim"]) == 0
    assert seen["inject"] is None  # [sim] inject of the configuration, if any


def test_inject_needs_sim(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["run", "--inject", "checksum=0.01"]) == 2
    assert "--inject needs --sim" in capsys.readouterr().err


def test_a_bad_inject_option_is_a_configuration_error(
    tmp_path, caplog: pytest.LogCaptureFixture
) -> None:
    import sinsd.daemon

    cfg = tmp_path / "sinsd.toml"
    cfg.write_text(f'[daemon]\nstate_directory = "{tmp_path / "state"}"\n', encoding="utf-8")
    with caplog.at_level(logging.ERROR, logger="sinsd"):
        status = sinsd.daemon.run(str(cfg), sim=True, inject="drdy_mis=0.1", environ={})
    assert status == sinsd.daemon.EXIT_CONFIG == 2
    assert "--inject: sim.inject: unknown fault 'drdy_mis'; did you mean 'drdy_miss'?" in (
        caplog.text
    )


# -- the world injecting ------------------------------------------------------------------


class _Collect:
    def __init__(self) -> None:
        self.imus: list[ImuSample] = []
        self.mags: list[MagSample] = []

    def imu(self, s: ImuSample) -> None:
        self.imus.append(s)

    def mag(self, s: MagSample) -> None:
        self.mags.append(s)

    def solution(self, sol: NavSolution, s: ImuSample) -> None:
        pass


@dataclasses.dataclass
class _Run:
    factory: SimFactory
    injected: Injected
    imu: object
    mag: object
    pipeline: Pipeline
    sink: _Collect

    def since_start_s(self, t_ns: int) -> float:
        return (t_ns - self.injected.started_ns) / NS


def _run(spec: str, seconds: float = 4.0, *, seed: int = 0, realtime: bool = False) -> _Run:
    """``seconds`` of a static world with ``spec``, brought up and sampled as ``simulate``
    does (``SimFactory``, ``open_sensors``, ``run_sync`` into a ``Pipeline``)."""
    sim = SimConfig(scenario="static", duration_s=60.0, seed=seed, inject=InjectSpec.parse(spec))
    factory = SimFactory(sim, realtime=realtime)
    sensors = open_sensors(factory, HardwareConfig())
    sink = _Collect()
    pipeline = Pipeline(None, sink, imu_period_s=1.0 / sensors.imu_rate_hz)
    with sensors:
        # Bring-up is over, yet nothing was injected: injection starts at the first burst.
        assert factory.world.injected == Injected()
        t_up = factory.clock_ns()
        run_sync(sensors, pipeline, t_up + round(seconds * NS), imu_timeout_s=seconds + 1)
    injected = factory.world.injected
    assert t_up <= injected.started_ns < t_up + NS // 10
    assert sensors.mag is not None
    return _Run(factory, injected, sensors.imu.stats, sensors.mag.stats, pipeline, sink)


def test_a_world_without_injection_is_unchanged() -> None:
    world = World("static", 5.0)
    assert world.imu_bus() is world.adis and world.mag_bus() is world.rm3100
    assert world.injected == Injected()
    factory = SimFactory(SimConfig(scenario="static", duration_s=5.0), realtime=False)
    assert factory.world.injected == Injected()
    factory.close()


def test_bring_up_survives_any_probability_then_every_burst_is_corrupt() -> None:
    r = _run("checksum=1", 1.0)
    # Only the sample read by the burst that started injection came through.
    assert r.pipeline.counters.imu_in == 1
    assert r.imu.corrupt_bursts == r.injected.checksum_read >= 195
    assert r.injected.checksum - r.injected.checksum_read <= 1  # one may still be pending


SPEC_ALL = (
    "checksum=0.02,counter_jump=0.005,drdy_miss=0.005,drdy_drop=0.005,imu_spi_error=0.005,"
    "mag_spi_error=0.005,mag_spi_burst=2,imu_dead=1+0.3,mag_dead=1.5+0.3,"
    "mag_disturbance=2+1,mag_saturation=2.5+0.3,time_jump=0.5"
)


def test_the_same_spec_and_seed_inject_the_same_faults_on_the_simulated_clock() -> None:
    a, b = _run(SPEC_ALL + ",seed=3"), _run(SPEC_ALL + ",seed=3")
    assert dataclasses.astuple(a.injected) == dataclasses.astuple(b.injected)
    assert a.imu == b.imu and a.mag == b.mag and a.pipeline.counters == b.pipeline.counters
    assert [s.t_ns for s in a.sink.imus] == [s.t_ns for s in b.sink.imus]
    c = _run(SPEC_ALL + ",seed=4")
    assert dataclasses.replace(c.injected, started_ns=0) != dataclasses.replace(
        a.injected, started_ns=0
    )
    # Every kind happened, and the driver's counters hold what reached it.
    inj = a.injected
    for name, value in dataclasses.asdict(inj).items():
        assert value > 0, name
    assert a.imu.corrupt_bursts == inj.checksum_read + inj.imu_dead_bursts
    assert a.imu.bus_errors == inj.imu_spi_failed_burst
    assert a.mag.bus_errors == inj.mag_spi_failed_data
    assert a.imu.lost_edges == inj.drdy_drop
    assert a.pipeline.counters.imu_out_of_order == inj.time_jump == 1


def _kind_checks() -> list[tuple[str, object]]:
    def checksum(r: _Run) -> None:
        assert r.injected.checksum >= 10
        assert r.imu.corrupt_bursts == r.injected.checksum_read >= r.injected.checksum - 1
        assert r.imu.missed_samples == r.imu.corrupt_bursts  # each one is a sample lost

    def counter_jump(r: _Run) -> None:
        assert r.injected.counter_jump >= 10
        assert r.imu.missed_samples == COUNTER_JUMP_SAMPLES * r.injected.counter_jump
        assert r.pipeline.counters.imu_in == r.imu.samples  # no sample lost, only skipped counts

    def drdy_miss(r: _Run) -> None:
        assert r.injected.drdy_miss >= 10
        assert r.imu.missed_samples == r.injected.drdy_miss
        assert r.imu.lost_edges == 0  # the kernel never saw them

    def drdy_drop(r: _Run) -> None:
        assert r.injected.drdy_drop >= 10
        assert r.imu.lost_edges == r.imu.missed_samples == r.injected.drdy_drop

    def imu_spi_error(r: _Run) -> None:
        inj = r.injected
        assert inj.imu_spi_error >= 10
        assert r.imu.bus_errors == inj.imu_spi_failed == inj.imu_spi_failed_burst
        assert inj.imu_spi_error - inj.imu_spi_failed <= 1

    def mag_spi_error(r: _Run) -> None:
        inj = r.injected
        assert inj.mag_spi_error >= 5
        assert r.mag.bus_errors == inj.mag_spi_failed == inj.mag_spi_failed_data
        assert 0 <= 2 * inj.mag_spi_error - inj.mag_spi_failed <= 2  # bursts of 2

    def time_jump(r: _Run) -> None:
        assert r.injected.time_jump == 2
        assert r.pipeline.counters.imu_out_of_order == 2  # dropped, never integrated
        t = [s.t_ns for s in r.sink.imus]
        assert np.all(np.diff(t) > 0)

    def imu_dead(r: _Run) -> None:
        inj = r.injected
        assert inj.imu_dead == 1
        assert r.imu.corrupt_bursts == inj.imu_dead_bursts > 90  # 0.5 s at 200 Hz
        assert r.imu.missed_samples >= 95
        assert r.pipeline.counters.time_gaps == 1
        t = np.array([r.since_start_s(s.t_ns) for s in r.sink.imus])
        assert not np.any((t > 1.01) & (t < 1.5))
        assert np.sum(t > 1.51) > 0.9 * 200 * (4.0 - 1.51)  # and it came back

    def mag_dead(r: _Run) -> None:
        assert r.injected.mag_dead == 1
        t = np.array([r.since_start_s(s.t_ns) for s in r.sink.mags])
        # (The first sample after it is stamped up to half a period before it is seen.)
        assert not np.any((t > 1.0) & (t < 1.49))
        assert np.sum(t > 1.52) > 100  # and it came back

    def mag_disturbance(r: _Run) -> None:
        assert r.injected.mag_disturbance == 1
        soft, hard = r.factory.ideal_calibration
        t = np.array([r.since_start_s(s.t_ns) for s in r.sink.mags])
        m = (np.array([s.mag_s_uT for s in r.sink.mags]) - hard) @ np.asarray(soft).T
        before = m[(t > 0.2) & (t < 0.9)].mean(axis=0)
        during = m[(t > 1.6) & (t < 2.4)].mean(axis=0)
        after = m[t > 3.6].mean(axis=0)
        assert np.linalg.norm(during - before) == pytest.approx(
            np.linalg.norm(MAG_DISTURBANCE_UT), abs=0.5
        )
        assert np.linalg.norm(after - before) < 0.1

    return [
        ("checksum=0.03", checksum),
        ("counter_jump=0.03", counter_jump),
        ("drdy_miss=0.03", drdy_miss),
        ("drdy_drop=0.03", drdy_drop),
        ("imu_spi_error=0.03", imu_spi_error),
        ("mag_spi_error=0.02,mag_spi_burst=2", mag_spi_error),
        ("time_jump=1,time_jump=2.5", time_jump),
        ("imu_dead=1+0.5", imu_dead),
        ("mag_dead=1+0.5", mag_dead),
        ("mag_disturbance=1+2", mag_disturbance),
    ]


@pytest.mark.parametrize(("spec", "check"), _kind_checks(), ids=[s for s, _ in _kind_checks()])
def test_each_kind_shows_in_the_counters_it_should(spec: str, check) -> None:
    check(_run(spec))


def test_a_magnetometer_error_burst_of_five_makes_its_driver_give_up() -> None:
    sim = SimConfig(scenario="static", duration_s=10.0, inject=InjectSpec.parse("mag_spi_error=1"))
    factory = SimFactory(sim, realtime=False)
    with open_sensors(factory, HardwareConfig()) as sensors:
        imu, mag = sensors.imu, sensors.mag
        assert mag is not None and imu.drdy is not None
        assert imu.drdy.wait(0.1) and sensors.read_imu() is not None  # injection starts
        with pytest.raises(BusError, match="5 transfers in a row failed"):
            for _ in range(1000):
                factory.sleep(0.001)
                mag.poll()
        inj = factory.world.injected
    assert inj.mag_spi_error == 1 and inj.mag_spi_failed == inj.mag_spi_failed_data == 5
    assert mag.stats.bus_errors == 5


def test_injection_runs_in_real_time_and_is_logged(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="sinsd"):
        r = _run("checksum=0.05,time_jump=0.5", 1.5, realtime=True)
    assert r.injected.checksum > 5 and r.imu.corrupt_bursts >= r.injected.checksum_read
    assert r.injected.checksum - r.injected.checksum_read <= 1
    assert r.injected.time_jump == 1
    assert "simulated faults: injecting checksum=0.05,time_jump=0.5 from now" in caplog.text
    assert f"simulated faults injected in all: checksum={r.injected.checksum} " in caplog.text
