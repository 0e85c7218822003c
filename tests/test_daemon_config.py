"""The daemon's configuration sections, runtime overrides, and the shipped systemd files."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from sinsd import config
from sinsd.config import ConfigError, SpiDevice
from sinsd.nav import mounting
from sinsd.sim.trajectory import SCENARIOS

ROOT = Path(__file__).resolve().parents[1]


def test_sim_scenarios_match_the_simulation():
    assert config.SIM_SCENARIOS == SCENARIOS


def test_daemon_sections_validate_lists_and_bounds():
    cfg = config.from_mapping(
        {
            "zenoh": {"listen": ["tcp/0.0.0.0:7500", "tcp/[::]:7501"], "mode": "client"},
            "daemon": {"cpu_affinity": [2, 3], "sched_priority": 40},
        }
    )
    assert cfg.zenoh.listen == ("tcp/0.0.0.0:7500", "tcp/[::]:7501")
    assert cfg.zenoh.mode == "client"
    assert cfg.daemon.cpu_affinity == (2, 3) and cfg.daemon.sched_priority == 40
    assert config.client_endpoints(cfg) == ("tcp/127.0.0.1:7500", "tcp/[::1]:7501")
    routed = config.from_mapping({"zenoh": {"connect": ["tcp/10.0.0.1:7447"]}})
    assert config.client_endpoints(routed) == ("tcp/10.0.0.1:7447",)
    for doc, msg in (
        ({"zenoh": {"listen": "tcp/127.0.0.1:7447"}}, "zenoh.listen: expected a list of strings"),
        ({"daemon": {"cpu_affinity": [1, True]}}, "daemon.cpu_affinity: expected a list of int"),
        ({"daemon": {"cpu_affinity": [4096]}}, "daemon.cpu_affinity: must be ≤ 4095"),
        ({"daemon": {"sched_priority": 120}}, "daemon.sched_priority: must be ≤ 99"),
        ({"daemon": {"sched_priority": -1}}, "daemon.sched_priority: must be ≥ 0"),
        ({"hardware": {"mag_cycle_count": 10}}, "hardware.mag_cycle_count: must be ≥ 30"),
        ({"hardware": {"mag_cycle_count": 401}}, "hardware.mag_cycle_count: must be ≤ 400"),
        ({"sim": {"imu_dead": "half"}}, "sim.imu_dead: 'half' is not one of"),
    ):
        with pytest.raises(ConfigError, match=re.escape(msg)):
            config.from_mapping(doc, "t.toml")


def test_spidev_address_and_state_directory(tmp_path):
    cfg = config.from_mapping({"hardware": {"mag_spi_device": "/dev/spidev1.2"}})
    assert cfg.hardware.imu_spi_device == SpiDevice(0, 0) == (0, 0)
    assert cfg.hardware.mag_spi_device == SpiDevice(bus=1, cs=2)
    assert cfg.hardware.mag_spi_device.path == "/dev/spidev1.2"
    assert config.to_document(cfg)["hardware"]["mag_spi_device"] == "/dev/spidev1.2"
    # A bad node is refused when the file is read, not when the device is opened.
    with pytest.raises(ConfigError, match=r"x.toml: hardware.imu_spi_device: expected /dev/spidev"):
        config.from_mapping({"hardware": {"imu_spi_device": "/dev/spi0"}}, "x.toml")
    set_dir = config.from_mapping({"daemon": {"state_directory": "st"}}, base_dir=tmp_path)
    assert set_dir.daemon.state_directory == str(tmp_path / "st")
    default = config.load(None)
    assert default.daemon.state_directory == ""
    env = {"STATE_DIRECTORY": "/var/lib/sinsd:/var/lib/other", "XDG_STATE_HOME": "/x"}
    assert config.state_directory(default, env) == Path("/var/lib/sinsd")
    assert config.state_directory(default, {"XDG_STATE_HOME": "/x"}) == Path("/x/sinsd")
    assert config.state_directory(set_dir, env) == tmp_path / "st"


def test_overrides_layer_on_the_file_and_round_trip_through_toml(tmp_path):
    path = tmp_path / "sinsd.toml"
    path.write_text('[gating]\nrecovery_s = 7.0\n[imu]\nmounting = "+Y-X+Z"\n')
    overrides = {
        "gating": {"mag_norm_tol_uT": 5.0},
        "imu": {"mounting": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
    }
    cfg = config.load_with_overrides(path, overrides, "state/overrides.toml")
    gating = cfg.navigation.gating
    assert gating.recovery_s == 7.0 and gating.mag_norm_tol_uT == 5.0
    assert cfg.navigation.C_bs_imu.tolist() == [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    text = config.dump_toml(overrides, "note")
    assert text.startswith("# note\n") and tomllib.loads(text) == {
        "gating": {"mag_norm_tol_uT": 5.0},
        "imu": {"mounting": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
    }
    with pytest.raises(
        ConfigError, match=r"state/overrides.toml: gating.mag_norm_tol_uT: must be > 0"
    ):
        config.load_with_overrides(path, {"gating": {"mag_norm_tol_uT": 0}}, "state/overrides.toml")
    jsonable = config.to_document(cfg)
    assert jsonable["zenoh"]["listen"] == ["tcp/127.0.0.1:7447"]
    assert jsonable["gating"]["recovery_s"] == 7.0 and jsonable["gating"]["mag_norm_tol_uT"] == 5.0
    # A mounting that permutes axes is shown as its axis string, whichever form set it.
    assert jsonable["imu"]["mounting"] == "+X+Y+Z"
    assert mounting.parse(jsonable["imu"]["mounting"]).tolist() == [[1, 0, 0], [0, 1, 0], [0, 0, 1]]


def test_example_config_documents_every_key_and_loads():
    path = ROOT / "systemd" / "sinsd.toml"
    cfg = config.load(path)
    assert cfg.daemon.sched_priority > 0
    text = path.read_text()
    sections = re.split(r"^\[(\w+)\]\s*$", text, flags=re.M)
    documented = {sections[i]: sections[i + 1] for i in range(1, len(sections), 2)}
    assert list(documented) == list(config.KEYS)
    for section, keys in config.KEYS.items():
        for key in keys:
            # The key (commented out at its default, or set), then its meaning.
            assert re.search(rf"^(# )?{key} =.*\n#     \S", documented[section], re.M), (
                f"{section}.{key} is not documented in {path.name}"
            )


def _unit(path: Path) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        if line and not line.startswith(("#", "[")):
            k, _, v = line.partition("=")
            out.setdefault(k, []).append(v)
    return out


def test_unit_keeps_devices_and_realtime_usable():
    u = _unit(ROOT / "systemd" / "sinsd.service")
    assert u["Type"] == ["notify"] and u["NotifyAccess"] == ["main"]
    assert u["Restart"] == ["on-failure"] and u["RestartPreventExitStatus"] == ["2"]
    assert u["WatchdogSec"] and u["StateDirectory"] == ["sinsd"]
    assert u["ConfigurationDirectory"] == ["sinsd"]
    assert u["ExecStart"][0].endswith("run --config /etc/sinsd/sinsd.toml")
    assert u["SupplementaryGroups"] == ["spi gpio"]
    assert sorted(u["DeviceAllow"]) == ["char-gpiochip rw", "char-spi rw"]
    assert u["PrivateDevices"] == ["no"]
    assert "RestrictRealtime" not in u and "CPUSchedulingPolicy" not in u
    assert (
        int(u["LimitRTPRIO"][0])
        >= config.load(ROOT / "systemd" / "sinsd.toml").daemon.sched_priority
    )
    # systemd has no trailing comments: a '#' inside a value would become part of it.
    assert not any("#" in v for vs in u.values() for v in vs)


@pytest.mark.parametrize(
    "endpoint, words",
    [
        ("tcp/127.0.0.1", r"expected tcp/<host>:<port>"),
        ("tcp/127.0.0.1:99999", r"expected tcp/<host>:<port>"),
        ("127.0.0.1:7447", r"expected <protocol>/<address>"),
        ("tpc/127.0.0.1:7447", r"expected <protocol>/<address>"),
        ("unixsock-stream/", r"the unixsock-stream endpoint needs an address"),
    ],
)
def test_a_malformed_endpoint_is_a_configuration_error(endpoint, words):
    # Not a transport failure at start (exit 1, restarted by systemd into the same error).
    for key in ("listen", "connect"):
        with pytest.raises(config.ConfigError, match=rf"zenoh\.{key}: '.*': {words}"):
            config.from_mapping({"zenoh": {key: [endpoint]}})


def test_wellformed_endpoints_load():
    cfg = config.from_mapping(
        {
            "zenoh": {
                "listen": ["tcp/0.0.0.0:7447", "tcp/[::1]:7448", "unixsock-stream//run/s.sock"],
                "connect": ["tls/router.local:7447", "udp/10.0.0.1:7447?iface=eth0"],
            }
        }
    )
    assert cfg.zenoh.listen[1] == "tcp/[::1]:7448"
