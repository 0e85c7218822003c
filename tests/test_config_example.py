"""The documented configuration is generated from the declarations and stays equal to them."""

from __future__ import annotations

import tomllib
from pathlib import Path

from sinsd import config

EXAMPLE = Path(__file__).resolve().parent.parent / "systemd" / "sinsd.toml"


def test_systemd_example_equals_the_declarations():
    # A default, unit or meaning changed in code without the documented file (or the other
    # way round) fails here: regenerate with `python -m sinsd.config > systemd/sinsd.toml`.
    assert EXAMPLE.read_text(encoding="utf-8") == config.example_toml(), (
        "systemd/sinsd.toml differs from the parameter declarations; regenerate it with "
        "`python -m sinsd.config > systemd/sinsd.toml`"
    )


def test_every_commented_default_is_the_codes_default():
    # Independent of the generator: uncomment each documented key and load it.
    cfg_default = config.to_document(config.load(None))
    seen = 0
    section = None
    for line in EXAMPLE.read_text(encoding="utf-8").splitlines():
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            continue
        text = line[2:] if line.startswith("# ") else line
        if section is None or " = " not in text or text.startswith(" "):
            continue
        name, _, value = text.partition(" = ")
        if name not in config.KEYS[section]:
            continue
        doc = tomllib.loads(f"v = {value}")["v"]
        if line.startswith("# "):
            assert doc == cfg_default[section][name], f"{section}.{name}"
        seen += 1
    documented_with_default = sum(
        1 for t in config.KEYS.values() for k in t.values() if k.default is not None
    )
    assert seen == documented_with_default


def test_example_loads_and_sets_what_the_service_needs():
    cfg = config.load(EXAMPLE)
    assert cfg.daemon.sched_priority == config.SERVICE_EXAMPLE["daemon.sched_priority"]
    assert cfg.hardware.imu_spi_device.path == "/dev/spidev0.0"
