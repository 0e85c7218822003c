import dataclasses
import math
import typing
from collections import Counter

import numpy as np
import pytest

from sinsd import config
from sinsd.nav import quat
from sinsd.nav.attitude_ekf import ArticleEkf, ArticleEkfParams
from sinsd.nav.dead_reckoning import DeadReckoningParams
from sinsd.nav.drift import DriftParams
from sinsd.nav.eskf import EskfParams
from sinsd.nav.gating import GatingParams
from sinsd.nav.magcal import MagCalibration
from sinsd.nav.navigator import Navigator, NavigatorParams
from sinsd.nav.stationary import StationaryParams
from sinsd.nav.strapdown import UncertaintyParams
from sinsd.nav.wahba import WahbaParams
from sinsd.nav.zupt import RulesParams
from sinsd.params import ParamError, specs
from synthetic import rotating, run


def load_text(tmp_path, text):
    p = tmp_path / "sinsd.toml"
    p.write_text(text)
    return config.load(p)


def test_defaults_and_navigator_params():
    cfg = config.load(None)
    assert cfg.source == "<defaults>" and dict(cfg.document) == {}
    p = cfg.navigation
    assert isinstance(p, NavigatorParams)
    assert p.frame == "enu"
    assert p.filter == "eskf"
    assert np.array_equal(p.C_bs_imu, np.eye(3))
    assert math.isclose(p.gating.mag_dip_tol_rad, math.radians(4.0))
    # The dataclass default is the file's default (1.5°), not a second value.
    assert p.align_angle_tol_rad == NavigatorParams().align_angle_tol_rad
    assert math.isclose(p.align_angle_tol_rad, math.radians(1.5))
    assert config.to_document(cfg)["navigation"]["align_angle_tol_deg"] == pytest.approx(1.5)


def test_values_are_converted_and_validated(tmp_path):
    cfg = load_text(
        tmp_path,
        """
[navigation]
frame = "ned"
[attitude]
gyro_noise_deg_s = 0.2
[imu]
mounting = "+Y+X-Z"
[gating]
mag_dip_tol_deg = 10
""",
    )
    p = cfg.navigation
    assert p.frame == "ned"
    assert math.isclose(p.ekf.gyro_noise_rad_s, math.radians(0.2))  # 1σ
    ekf = ArticleEkf(p.ekf)
    ekf.initialise(quat.IDENTITY, np.zeros(3), np.full(3, 1e-2))
    assert np.allclose(ekf.gyro_var_rad2_s2, math.radians(0.2) ** 2)  # R is its square
    assert np.array_equal(p.C_bs_imu @ [1, 2, 3], [2, 1, -3])
    assert math.isclose(p.gating.mag_dip_tol_rad, math.radians(10))
    doc = config.to_document(cfg)
    assert doc["imu"]["mounting"] == "+Y+X-Z"
    assert doc["attitude"]["gyro_noise_deg_s"] == pytest.approx(0.2)


@pytest.mark.parametrize(
    "text, words",
    [
        ('[navigation]\nfram = "enu"\n', r"navigation\.fram: unknown key; did you mean 'frame'"),
        ('[navigaton]\nframe = "enu"\n', r"navigaton: unknown key; did you mean 'navigation'"),
        ("[eskf]\nrest_acc_max_s = 0.5\n", r"eskf\.rest_acc_max_s: .*belongs in \[vehicle\]"),
        ('[navigation]\nframe = "xyz"\n', r"navigation\.frame: 'xyz' is not one of enu, ned"),
        ('[gating]\nrecovery_s = "10"\n', r"gating\.recovery_s: expected a number, got str"),
        ("[gating]\nrecovery_s = -1\n", r"gating\.recovery_s: must be > 0"),
        ("[gating]\nrecovery_s = true\n", r"gating\.recovery_s: expected a number, got bool"),
        ('[imu]\nmounting = "+X+Y-Z"\n', r"imu\.mounting: .*reflection"),
        ("navigation = 3\n", r"navigation: expected a table"),
        ("[navigation\n", r"not valid TOML"),
        ("[attitude]\nobs_tilt_sigma_deg = 0\n", r"attitude\.obs_tilt_sigma_deg: must be > 0"),
        ('[hardware]\nimu_spi_device = "/dev/spi0"\n', r"hardware\.imu_spi_device: expected"),
        ("[navigation]\nalign_min_s = 40.0\n", r"navigation\.align_min_s: must not exceed"),
    ],
)
def test_errors_name_the_key_path(tmp_path, text, words):
    with pytest.raises(config.ConfigError, match=words):
        load_text(tmp_path, text)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(config.ConfigError, match="cannot read"):
        config.load(tmp_path / "nope.toml")


def test_magcal_round_trip_and_relative_path(tmp_path):
    S = np.array([[1.1, 0.02, 0.0], [0.02, 0.95, 0.01], [0.0, 0.01, 1.0]])
    cal = MagCalibration(
        hard_iron_uT=np.array([1.0, -2.0, 3.5]),
        soft_iron=S,
        radius_uT=48.0,
        rms_residual_uT=0.2,
        rms_residual_pct=0.4,
        coverage=0.9,
        condition=1.2,
        samples=1234,
    )
    config.write_magcal(tmp_path / "magcal.toml", cal)
    cfg = load_text(tmp_path, '[magnetometer]\ncalibration = "magcal.toml"\n')
    assert cfg.presets.calibration == str(tmp_path / "magcal.toml")
    p = cfg.navigation
    assert np.allclose(p.mag_hard_iron_uT, [1.0, -2.0, 3.5])
    assert np.allclose(p.mag_soft_iron, S)
    back = config.load_magcal(tmp_path / "magcal.toml")
    assert back.samples == 1234 and math.isclose(back.radius_uT, 48.0)


@pytest.mark.parametrize(
    "body, words",
    [
        ("hard_iron_uT = [1, 2]\nsoft_iron = [[1,0,0],[0,1,0],[0,0,1]]", "3 finite numbers"),
        ("hard_iron_uT = [1, 2, 3]\nsoft_iron = [[1,0,0],[0,1,0],[0,0,-1]]", "reflection"),
        ("hard_iron_uT = [1, 2, 3]", r"soft_iron: missing"),
        ("hard_iron_uT = [1, 2, 3]\nsoft_iron = [[1,0,0],[0,1,0],[0,0,1]]\nbias = 1", "unknown"),
    ],
)
def test_bad_calibration_files(tmp_path, body, words):
    p = tmp_path / "bad.toml"
    p.write_text("[magnetometer]\n" + body + "\n")
    with pytest.raises(config.ConfigError, match=words):
        config.load_magcal(p)


def test_asymmetric_soft_iron_is_a_config_error(tmp_path):
    p = tmp_path / "asym.toml"
    p.write_text(
        "[magnetometer]\nhard_iron_uT = [0, 0, 0]\n"
        "soft_iron = [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]\n"
    )
    with pytest.raises(config.ConfigError, match="symmetric"):
        config.load_magcal(p)


# -- the keys and the declarations ----------------------------------------------------------


def _reachable(cls, where=""):
    """(dataclass, attribute path from Config) of every dataclass inside ``cls``."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            sub = f"{where}.{f.name}" if where else f.name
            yield typ, sub
            yield from _reachable(typ, sub)


PARAMETER_CLASSES = {
    NavigatorParams,
    ArticleEkfParams,
    EskfParams,
    GatingParams,
    WahbaParams,
    DeadReckoningParams,
    StationaryParams,
    RulesParams,
    DriftParams,
    UncertaintyParams,
    config.HardwareConfig,
    config.ZenohConfig,
    config.RecordConfig,
    config.Ros2Config,
    config.DaemonConfig,
    config.SimConfig,
    config.Presets,
}


def test_every_configurable_parameter_is_exactly_one_key():
    reached = list(_reachable(config.Config))
    assert {cls for cls, _ in reached} == PARAMETER_CLASSES
    keys = [k for table in config.KEYS.values() for k in table.values()]
    by_field = Counter((k.part.where, k.field) for k in keys)
    declared = set()
    for cls, where in reached:
        for f, s, _ in specs(cls):
            if not s.config:
                assert (where, f.name) not in by_field, f"internal {cls.__name__}.{f.name}"
                continue
            declared.add((where, f.name))
            assert by_field[(where, f.name)] == 1, f"{cls.__name__}.{f.name} ({where})"
            [key] = [k for k in keys if (k.part.where, k.field) == (where, f.name)]
            assert key.spec is s and key.part.cls is cls
            if s.angular:  # given in degrees
                assert "_deg" in key.name and "_rad" not in key.name, key.path
    # ...and no key without a declaration behind it.
    assert set(by_field) == declared
    assert len(keys) == len(declared)


def test_every_declaration_validates_its_dataclass():
    seen = 0
    for cls, _ in _reachable(config.Config):
        for f, s, typ in specs(cls):
            if s.parse is not None:
                continue
            many = typing.get_origin(typ) is tuple
            bad = []
            if s.gt is not None:
                bad.append((s.gt, "must be >"))
            if s.ge is not None:
                bad.append((s.ge - 1, "must be ≥"))
            if s.le is not None:
                bad.append((s.le + 1, "must be ≤"))
            if s.choices:
                bad.append(("bogus", "'bogus' is not one of"))
            for value, words in bad:
                with pytest.raises(ParamError, match=rf"^{cls.__name__}\.{f.name}: {words}"):
                    cls(**{f.name: (value,) if many else value})
                seen += 1
    assert seen > 60
    assert issubclass(ParamError, ValueError)


def test_a_key_in_degrees_reaches_the_navigator_in_radians(tmp_path):
    cfg = load_text(tmp_path, "[gating]\nacc_dir_tol_deg = 30\n[navigation]\nalign_max_s = 1.0\n")
    assert cfg.navigation.gating.acc_dir_tol_rad == math.radians(30)
    assert cfg.navigation.gating.mag_dip_tol_rad == math.radians(4)  # the default
    nav = Navigator(cfg.navigation)
    run(nav, rotating(100, 1.5, []))
    assert nav.aligned and nav.gating.acc_dir.tol == math.radians(30)
    # Every angular key: degrees in the file and the document, radians in the dataclass.
    for section, table in config.KEYS.items():
        for name, key in table.items():
            if not key.spec.angular:
                continue
            cfg = config.from_mapping({section: {name: 3}})
            obj = cfg
            for attr in key.part.where.split("."):
                obj = getattr(obj, attr)
            assert getattr(obj, key.field) == pytest.approx(math.radians(3), rel=1e-15)
            assert config.to_document(cfg)[section][name] == pytest.approx(3, rel=1e-15)


RENAMED = {
    "rest_factor": ("rest_enter_factor", 1.3),
    "motion_factor": ("rest_exit_factor", 1.6),
    "drift": ("drift_enabled", False),
    "pos_offset_sigma_m_s2": ("acc_offset_sigma_m_s2", 0.01),
    "pos_offset_walk_m_s2_sqrt_s": ("acc_offset_walk_m_s2_sqrt_s", 0.02),
}


@pytest.mark.parametrize("old", RENAMED)
def test_a_renamed_key_names_its_new_name(tmp_path, old):
    new, value = RENAMED[old]
    with pytest.raises(
        config.ConfigError,
        match=rf"sinsd\.toml: dead_reckoning\.{old}: renamed to dead_reckoning\.{new}$",
    ):
        load_text(tmp_path, f"[dead_reckoning]\n{old} = {str(value).lower()}\n")
    # The new name takes the same value.
    cfg = config.from_mapping({"dead_reckoning": {new: value}})
    assert config.to_document(cfg)["dead_reckoning"][new] == value


@pytest.mark.parametrize(
    "given",
    [
        {},
        {
            "navigation": {"frame": "initial", "align_max_s": 12.5},
            "attitude": {"gyro_noise_deg_s": 0.3, "obs_tilt_sigma_deg": 3.3},
            "gating": {"acc_dir_tol_deg": 33.3},
            "imu": {"mounting": [[0.6, -0.8, 0.0], [0.8, 0.6, 0.0], [0.0, 0.0, 1.0]]},
            "magnetometer": {"mounting": "+Y-X+Z"},
            "dead_reckoning": {"profile": "chair", "clip": False, "turn_rate_deg_s": 7.5},
            "hardware": {"mag_spi_device": "/dev/spidev1.2", "mag_enabled": False},
            "zenoh": {"listen": ["tcp/0.0.0.0:7500"], "mode": "client"},
            "daemon": {"cpu_affinity": [1, 3], "sched_priority": 20},
            "sim": {"scenario": "tumble", "seed": 7},
        },
    ],
    ids=["defaults", "set"],
)
def test_the_document_round_trips(given):
    cfg = config.from_mapping(given)
    doc = config.to_document(cfg)
    assert set(doc) == set(config.KEYS)
    assert all(set(doc[s]) == set(config.KEYS[s]) for s in doc)  # every key, effective
    again = config.from_mapping(doc)
    assert config.to_document(again) == doc
    for section, table in given.items():
        for name, value in table.items():
            shown = doc[section][name]
            if isinstance(value, list) and value and isinstance(value[0], list):
                assert np.allclose(shown, value), f"{section}.{name}"
            elif isinstance(value, float):
                assert shown == pytest.approx(value, rel=1e-12), f"{section}.{name}"
            else:
                assert shown == value, f"{section}.{name}"


def test_vehicle_kind_presets_the_constraints_it_does_not_override():
    wheeled = config.from_mapping({"vehicle": {"kind": "wheeled"}}).navigation.eskf
    assert wheeled.planar and wheeled.nonholonomic
    chair = config.from_mapping({"vehicle": {"kind": "chair", "planar": False}}).navigation.eskf
    assert not chair.planar and not chair.nonholonomic
    assert chair.rest_sway_max_rad > 0 and chair.rest_sway_max_hz == 5.0
    assert wheeled.rest_sway_max_rad > 0 and wheeled.rest_sway_max_hz == 5.0
    hand = config.from_mapping({"vehicle": {"kind": "handheld"}}).navigation.eskf
    assert hand.speed_sigma_m_s == 0.5
    generic = config.load(None).navigation.eskf
    assert not generic.planar and generic.speed_sigma_m_s is None
    with pytest.raises(config.ConfigError, match="kind"):
        config.from_mapping({"vehicle": {"kind": "boat"}})


def test_a_vehicle_kind_presets_the_acceleration_error_an_eskf_key_overrides():
    """A motion-controlled robot leaves less unmodelled acceleration than a hand or a
    pusher; the kind presets it in [eskf], where a value given wins, and the generated
    file says so."""
    mapping = config.from_mapping
    assert mapping({"vehicle": {"kind": "wheeled"}}).navigation.eskf.acc_rate_error == 0.01
    for kind in ("chair", "handheld", "generic"):
        assert mapping({"vehicle": {"kind": kind}}).navigation.eskf.acc_rate_error == 0.1
    assert config.load(None).navigation.eskf.acc_rate_error == 0.1
    given = mapping({"vehicle": {"kind": "wheeled"}, "eskf": {"acc_rate_error": 0.05}})
    assert given.navigation.eskf.acc_rate_error == 0.05
    again = config.override(given, "vehicle.kind", "chair")
    assert again.navigation.eskf.acc_rate_error == 0.05
    comments = " ".join(line.lstrip("# ") for line in config.example_toml().splitlines())
    assert "(kind; wheeled: 0.01)" in " ".join(comments.split())
    plain = config.override(mapping({"vehicle": {"kind": "wheeled"}}), "vehicle.kind", "chair")
    assert plain.navigation.eskf.acc_rate_error == 0.1  # the preset goes with the kind
    chair = mapping({"vehicle": {"kind": "chair"}}).navigation.eskf
    assert chair.rest_glide_max_s == 10.0
    mine = mapping({"vehicle": {"kind": "chair", "rest_glide_max_s": 3.0}}).navigation.eskf
    assert mine.rest_glide_max_s == 3.0


def test_an_override_leaves_the_other_keys_as_they_were(tmp_path):
    """override() parses the document again: its angles must still be in degrees and its
    relative paths relative to the file (they were converted twice once)."""
    path = tmp_path / "sinsd.toml"
    path.write_text(
        "[navigation]\nalign_angle_tol_deg = 3.0\n[vehicle]\nrest_sway_max_deg = 3.0\n"
        '[daemon]\nstate_directory = "state"\n'
    )
    cfg = config.load(path)
    again = config.override(cfg, "vehicle.kind", "chair")
    for c in (cfg, again):
        assert c.navigation.align_angle_tol_rad == pytest.approx(math.radians(3.0))
        assert c.navigation.eskf.rest_sway_max_rad == pytest.approx(math.radians(3.0))
    assert again.navigation.eskf.planar
    assert again.daemon.state_directory == cfg.daemon.state_directory == str(tmp_path / "state")
