"""Control of a running daemon: configuration layers, calibration, and what Zenoh may set.

Layers, each later one winning: the configuration file; overrides set over Zenoh
(``overrides.toml`` in the state directory); the calibration set over Zenoh
(``magcal.toml`` there), else the file's ``[magnetometer] calibration``, else (simulated
world) its ideal calibration. Sets are validated like a file and persisted before they
are applied; ``sinsd config show|clear`` lists and removes the persisted files.

Who may set them is ``[zenoh] control`` (:func:`zenoh_access`), enforced by the Zenoh
session's access control; a reset needs the explicit request ``{"reset": true}``
(:func:`reset_requested`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Final

from sinsd import config
from sinsd.config import Config, ConfigError
from sinsd.transport.session import (
    RESET_REQUEST,
    Control,
    Keys,
    TlsSettings,
    TransportError,
    ZenohSettings,
    is_exact,
    query_text,
    reply_error,
    reply_json,
    runtime_directory,
    socket_name,
)

__all__ = [
    "MAGCAL_FILE",
    "OVERRIDES_FILE",
    "Queries",
    "Settings",
    "reset_requested",
    "zenoh_access",
]

log = logging.getLogger("sinsd")

OVERRIDES_FILE: Final = "overrides.toml"
MAGCAL_FILE: Final = "magcal.toml"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


_TLS_KEYS: Final = ("tls_root_ca_certificate", "tls_certificate", "tls_private_key")


def zenoh_access(
    cfg: Config, keys: Keys, environ: Mapping[str, str] | None = None
) -> tuple[ZenohSettings, Control]:
    """The daemon's Zenoh session settings and who may use its control queryables, from
    ``[zenoh]``; ConfigError for contradictory keys (before anything is opened)."""
    z = cfg.zenoh

    def fail(key: str, msg: str) -> ConfigError:
        return ConfigError(f"{cfg.source}: zenoh.{key}: {msg}")

    tls = None
    given = [k for k in _TLS_KEYS if getattr(z, k)]
    if given:
        missing = [k for k in _TLS_KEYS if k not in given]
        if missing:
            raise fail(missing[0], f"needed with {', '.join(given)} (mutual TLS needs all three)")
        tls = TlsSettings(z.tls_root_ca_certificate, z.tls_certificate, z.tls_private_key)
        try:
            tls.check()
        except TransportError as exc:
            raise ConfigError(f"{cfg.source}: zenoh: {exc}") from None
    tls_endpoints = [e for e in (*z.listen, *z.connect) if e.startswith("tls/")]
    if tls is None and tls_endpoints:
        raise fail("tls_certificate", f"{tls_endpoints[0]} needs {', '.join(_TLS_KEYS)}")
    if tls is None and z.control_tls:
        raise fail("control_tls", f"needs {', '.join(_TLS_KEYS)}")
    mode = z.control
    if mode == "local" and z.mode == "client":
        log.warning(
            "[zenoh] control = 'local' needs mode = 'peer' (a client session cannot listen "
            "on the control socket): the control queryables are off"
        )
        mode = "off"
    socket = z.control_socket or str(runtime_directory(environ) / socket_name(keys.prefix))
    try:
        control = Control(mode, socket if mode == "local" else "", z.control_tls)
    except TransportError as exc:
        raise fail("control_socket", str(exc)) from None
    settings = ZenohSettings(
        z.mode,
        (*z.listen, *control.listen),
        z.connect,
        z.multicast_scouting,
        tls,
        control.access_control(keys),
    )
    return settings, control


def reset_requested(text: str | None) -> bool:
    """True for the explicit reset request, a JSON object with ``"reset": true``."""
    if not text:
        return False
    try:
        doc = json.loads(text)
    except json.JSONDecodeError:
        return False
    return isinstance(doc, dict) and doc.get("reset") is True


def parse_document(text: str, what: str) -> dict[str, Any]:
    """A JSON object or a TOML document (whichever the text is)."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{what}: neither a JSON object nor TOML: {exc}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{what}: expected an object of sections, got {type(doc).__name__}")
    return doc


class Settings:
    """The daemon's effective configuration and where each part came from.

    ``ideal`` is the simulated world's (soft iron, hard iron), used when no calibration is
    configured; a calibration set against the simulated world lives apart
    (``<state>/sim``) so that it can never reach real hardware.
    """

    def __init__(
        self,
        config_path: str | None,
        *,
        sim: bool,
        environ: Mapping[str, str] | None = None,
    ) -> None:
        self.config_path = config_path
        base = config.load(config_path)
        state = config.state_directory(base, environ)
        self.state_dir = state / "sim" if sim else state
        self.sim = sim
        self.overrides: dict[str, dict[str, Any]] = {}
        path = self.state_dir / OVERRIDES_FILE
        if path.exists():
            self.overrides = config.read_toml(path)
            bad = [s for s in self.overrides if s in config.RESTART_SECTIONS]
            if bad:
                raise ConfigError(
                    f"{path}: sections {', '.join(bad)} cannot be overridden at run time; "
                    "set them in the configuration file"
                )
            log.info("configuration overrides from %s", path)
        self.ideal: tuple[Any, Any] | None = None
        self.cfg = self._effective(
            config.load_with_overrides(config_path, self.overrides, str(path))
        )

    def _effective(self, cfg: Config) -> Config:
        """``cfg`` with the calibration that wins; sets :attr:`calibration_source`."""
        persisted = self.state_dir / MAGCAL_FILE
        if persisted.exists():
            cal = config.load_magcal(persisted)
            self.calibration_source = f"set over zenoh ({persisted})"
            return config.with_calibration(cfg, cal.hard_iron_uT, cal.soft_iron)
        if cfg.presets.calibration:
            self.calibration_source = f"configuration ({cfg.presets.calibration})"
            return cfg
        if self.ideal is not None:
            soft, hard = self.ideal
            self.calibration_source = "the simulated world's ideal calibration"
            return config.with_calibration(cfg, hard, soft)
        self.calibration_source = "none (uncalibrated)"
        return cfg

    def use_ideal_calibration(self, ideal: tuple[Any, Any] | None) -> None:
        """The simulated world's calibration, for when none is configured."""
        self.ideal = ideal
        self.cfg = self._effective(self.cfg)

    # -- what Zenoh may set --

    def set_config(self, text: str) -> Config:
        """Validate and persist overrides (JSON or TOML ``{section: {key: value}}``)."""
        doc = parse_document(text, "config")
        restart = [s for s in doc if s in config.RESTART_SECTIONS]
        if restart:
            raise ConfigError(
                f"config: [{'], ['.join(restart)}] cannot change at run time: edit "
                f"{self.cfg.source} and restart sinsd"
            )
        if "calibration" in doc.get("magnetometer", {}):
            raise ConfigError("config: set the calibration through the calibration queryable")
        # From the file as it is now, not as it was at start: `sinsd config clear` may
        # have removed it meanwhile, and a set must not write cleared overrides back.
        path = self.state_dir / OVERRIDES_FILE
        current = config.read_toml(path) if path.exists() else {}
        merged = config.merge_overrides(current, doc)
        cfg = self._effective(config.load_with_overrides(self.config_path, merged, "config"))
        self.state_dir.mkdir(parents=True, exist_ok=True)
        _atomic_write(
            self.state_dir / OVERRIDES_FILE,
            config.dump_toml(merged, "sinsd configuration overrides, set over zenoh"),
        )
        self.overrides = merged
        self.cfg = cfg
        return cfg

    def set_calibration(self, text: str) -> Config:
        """Validate and persist a calibration (``hard_iron_uT`` and ``soft_iron``)."""
        doc = parse_document(text, "calibration")
        table = doc.get("magnetometer", doc)
        if not isinstance(table, dict):
            raise ConfigError("calibration: expected an object with hard_iron_uT and soft_iron")
        self.state_dir.mkdir(parents=True, exist_ok=True)
        path = self.state_dir / MAGCAL_FILE
        tmp = path.with_name(f".{path.name}.new")
        try:
            tmp.write_text(
                config.dump_toml({"magnetometer": table}, "set over zenoh"), encoding="utf-8"
            )
            config.load_magcal(tmp)  # the file format's own validation
        except ConfigError as exc:
            tmp.unlink(missing_ok=True)
            raise ConfigError(str(exc).replace(str(tmp), "calibration")) from None
        os.replace(tmp, path)
        self.cfg = self._effective(self.cfg)
        return self.cfg

    # -- what Zenoh may read --

    def config_doc(self) -> dict[str, Any]:
        return {
            "source": self.cfg.source,
            "overrides": self.overrides,
            "overrides_file": str(self.state_dir / OVERRIDES_FILE),
            "restart_sections": list(config.RESTART_SECTIONS),
            "values": config.to_document(self.cfg),
        }

    def calibration_doc(self) -> dict[str, Any]:
        p = self.cfg.navigation
        return config.calibration_document(
            p.mag_hard_iron_uT, p.mag_soft_iron, source=self.calibration_source
        )


class Queries:
    """The daemon's queryables: status for anyone the transport admits; config,
    calibration and reset (``@cfg``) as the access control of ``zenoh_access`` allows.
    A set must name its exact key, and a reset needs its explicit request payload. A new
    configuration restarts the navigator (``restart``); a new calibration is handed to the
    running one (``recalibrate``, default ``restart``)."""

    def __init__(
        self,
        settings: Settings,
        keys: Keys,
        status: Callable[[], Any],
        reset: Callable[[], None],
        restart: Callable[[Config], None],
        recalibrate: Callable[[Config], None] | None = None,
    ) -> None:
        self.settings = settings
        self.keys = keys
        self._status = status
        self._reset = reset
        self._restart = restart
        self._recalibrate = recalibrate or restart

    def serve(self, name: str, query: Any) -> None:
        """Answer one query (on the loop thread)."""
        keys = self.keys
        try:
            text = query_text(query)
            if name == "status":
                reply_json(query, keys.status, self._status().to_dict())
            elif name == "reset":
                # Only the explicit request on the exact key: a get, or a wildcard such as
                # sinsd/*/@cfg/*, resets nothing.
                if not (is_exact(query, keys.reset) and reset_requested(text)):
                    reply_error(
                        query,
                        f"reset: send the payload {RESET_REQUEST.decode()} to {keys.reset} "
                        "itself; a get without it, or on a wildcard, resets nothing",
                    )
                    return
                self._reset()
                reply_json(query, keys.reset, {"reset": True})
            elif name == "config":
                if text:
                    self._exact_for_set(query, keys.config)
                    self._restart(self.settings.set_config(text))
                reply_json(query, keys.config, self.settings.config_doc())
            elif name == "calibration":
                if text:
                    self._exact_for_set(query, keys.calibration)
                    self._recalibrate(self.settings.set_calibration(text))
                reply_json(query, keys.calibration, self.settings.calibration_doc())
            else:
                reply_error(query, f"unknown queryable {name!r}")
        except ConfigError as exc:
            reply_error(query, str(exc))
        except Exception as exc:
            log.exception("query %s failed", name)
            with contextlib.suppress(Exception):
                reply_error(query, f"{name}: internal error: {exc!r}")

    @staticmethod
    def _exact_for_set(query: Any, key: str) -> None:
        """A set must name its key: one wildcard query must not change every daemon."""
        if not is_exact(query, key):
            raise ConfigError(
                f"a set must be sent to {key} itself, not to {query.key_expr}; nothing changed"
            )
