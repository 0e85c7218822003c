"""The ``sinsd`` command line: thin wrappers over the library."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from sinsd import __version__


class CliError(Exception):
    """A user-facing failure: printed without a traceback, exit status 2."""


def _open_out(path: str | None):
    if path is None or path == "-":
        return sys.stdout, False
    try:
        return open(path, "w", encoding="utf-8", newline=""), True
    except OSError as exc:
        raise CliError(f"{path}: cannot write: {exc.strerror}") from None


class _ReplaySink:
    """Pose rows for ``replay``, and the attitudes a truth report needs."""

    def __init__(self, writer, keep: bool) -> None:
        self.writer = writer
        self.poses: list[tuple[int, int, float, float, float, float]] | None = [] if keep else None
        self.n = 0

    def imu(self, s) -> None:
        pass

    def mag(self, s) -> None:
        pass

    def solution(self, sol, s) -> None:
        self.writer.write(sol)
        self.n += 1
        if self.poses is not None:
            q = sol.q_nb
            self.poses.append((sol.t_ns, int(sol.flags), q[0], q[1], q[2], q[3]))


def cmd_replay(args: argparse.Namespace) -> int:
    from sinsd import config
    from sinsd.nav.navigator import Navigator
    from sinsd.pipeline import Pipeline
    from sinsd.recording import PoseCsvWriter, RecordingError

    rec, samples = _open_recording(args.input)
    if rec is not None and args.config is None:
        from sinsd.record import recorded_config

        cfg = recorded_config(rec)
        print(f"replay: the configuration recorded in {args.input}", file=sys.stderr)
    else:
        cfg = config.load(args.config)
    if args.calibration:
        cfg = config.override(cfg, "magnetometer.calibration", args.calibration, Path.cwd())
    nav = Navigator(cfg.navigation)
    truth = _load_truth(args.truth) if args.truth else None
    # Poses go to a file beside --out, renamed over it only when the whole input was
    # read: a bad input never destroys an earlier pose file (the partial one is kept).
    dest = None if args.out is None or args.out == "-" else Path(args.out)
    if dest is not None and dest.exists() and not dest.is_file():
        dest = None  # a device or FIFO (/dev/stdout): written in place
    partial = None if dest is None else dest.with_name(dest.name + ".partial")
    out, close = _open_out(args.out if partial is None else str(partial))
    t0 = time.perf_counter()
    sink = _ReplaySink(PoseCsvWriter(out), keep=truth is not None)
    pipeline = Pipeline(nav, sink, imu_period_s=rec.imu_period_s if rec is not None else None)
    try:
        if rec is not None:
            from sinsd.record import feed

            feed(pipeline, rec)
        else:
            pipeline.feed(samples)
    except RecordingError as exc:
        if partial is None:
            raise
        if sink.n == 0:
            partial.unlink(missing_ok=True)
            raise
        raise CliError(f"{exc} (the {sink.n} poses before it are in {partial})") from None
    finally:
        if close:
            out.close()
    if partial is not None and dest is not None:
        partial.replace(dest)
    _warn_truncated("replay", rec)
    c, pc = nav.counters, pipeline.counters
    if pc.imu_in == 0:
        raise CliError(f"{args.input}: no IMU samples (magnetometer rows only): nothing to replay")
    elapsed = time.perf_counter() - t0
    gaps = "".join(
        f"\nreplay: time gap of {g.length_s:.3f} s before t = {g.t_ns / 1e9:.3f} s"
        for g in pipeline.gaps[:20]
    )
    print(
        f"replay: {pc.imu_in} IMU and {pc.mag_in} field samples, {sink.n} poses in "
        f"{elapsed:.2f} s ({sink.n / max(elapsed, 1e-9):.0f} poses/s); aligned={nav.aligned}; "
        f"acc rejected {c.acc_rejected}, mag applied {c.mag_applied}, "
        f"rejected {c.mag_rejected}, stale {c.mag_stale}; duplicate or out-of-order "
        f"samples {pc.imu_duplicate + pc.imu_out_of_order} IMU, "
        f"{pc.mag_duplicate + pc.mag_out_of_order} field; time gaps {pc.time_gaps}" + gaps,
        file=sys.stderr,
    )
    dropped = pc.imu_duplicate + pc.imu_out_of_order + pc.mag_duplicate + pc.mag_out_of_order
    if args.strict and (pc.time_gaps or dropped):
        print(
            f"replay: --strict: {pc.time_gaps} time gaps (longest {pc.longest_gap_s:.3f} s) "
            f"and {dropped} duplicate or out-of-order samples in {args.input}",
            file=sys.stderr,
        )
        return 2
    if not nav.aligned:
        print(
            "replay: warning: the recording never completed the initial alignment "
            "(it needs a rest at the start)",
            file=sys.stderr,
        )
    if truth is not None:
        print(_truth_report(sink.poses, truth), file=sys.stderr)
    return 0


def _open_recording(path: str):
    """(MCAP recording or None, its samples in pipeline order): MCAP by its magic,
    otherwise a sensor CSV."""
    from sinsd import mcapfile
    from sinsd.recording import read_sensor_samples

    if mcapfile.is_mcap(path):
        rec = mcapfile.read(path)
        return rec, rec.samples()
    return None, read_sensor_samples(path)


def _warn_truncated(command: str, rec) -> None:
    if rec is not None and rec.truncated:
        print(
            f"{command}: warning: {rec.path} ends early ({rec.truncated}); everything "
            "before its last whole chunk was read",
            file=sys.stderr,
        )


def _load_truth(path: str):
    import numpy as np

    from sinsd.recording import read_pose_csv

    table = read_pose_csv(path)
    return (np.rint(table.t_s * 1e9).astype(np.int64), table.q_nb)


def _truth_report(poses: list, truth) -> str:
    """Attitude error against a truth CSV over the aligned poses (nav frames must agree)."""
    import numpy as np

    from sinsd.nav.attitude_error import attitude_errors_rad
    from sinsd.samples import NavFlags

    t_true, q_true = truth
    a = np.array(poses, dtype=float).reshape(-1, 6)
    aligned = (a[:, 1].astype(np.int64) & int(NavFlags.ALIGNED)) > 0
    t = a[aligned, 0].astype(np.int64)
    idx = np.searchsorted(t_true, t)
    ok = (idx < len(t_true)) & (t_true[np.minimum(idx, len(t_true) - 1)] == t)
    if not np.any(ok):
        return "replay: no aligned pose has a truth row at its time (compare needs the same t_s)"
    e = attitude_errors_rad(a[aligned][ok, 2:6], q_true[idx[ok]])
    tot = np.degrees(e.total_rad)

    def rms(x: np.ndarray) -> float:
        return float(np.degrees(np.sqrt(np.mean(x**2))))

    return (
        f"replay: attitude error vs truth over {int(ok.sum())} aligned poses: "
        f"mean {tot.mean():.2f}°, rms {rms(e.total_rad):.2f}°, p95 {np.percentile(tot, 95):.2f}°, "
        f"max {tot.max():.2f}°; heading rms {rms(e.heading_rad):.2f}°, "
        f"inclination rms {rms(e.inclination_rad):.2f}°"
    )


def cmd_calibrate(args: argparse.Namespace) -> int:
    import contextlib
    import os

    if args.live:
        if args.input:
            raise CliError("give a recording or --live, not both")
        return _calibrate_live(args)
    if not args.input:
        raise CliError("give a recording (sensor CSV or MCAP) or --live")
    if not args.out:
        raise CliError("--out is required: the calibration TOML to write")
    for flag in ("yes", "force", "no_send", "duration"):
        if getattr(args, flag) not in (None, False):
            raise CliError(f"--{flag.replace('_', '-')} goes with --live")

    import numpy as np

    from sinsd import config
    from sinsd.nav import magcal

    def same(a: Path, b: Path) -> bool:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return os.path.abspath(a) == os.path.abspath(b)

    def target(path: str, option: str) -> Path:
        """Where ``option`` will write (a link to a file: that file), checked before any
        work is done."""
        dest = Path(path)
        if dest.is_symlink() and dest.is_file():
            dest = dest.resolve()
        if dest.is_dir():
            raise CliError(f"{path}: {option} is a directory; give a file name")
        if not dest.parent.is_dir():
            state = "is not a directory" if dest.parent.exists() else "does not exist"
            raise CliError(f"{path}: cannot write {option}: folder {dest.parent} {state}")
        if not os.access(dest.parent, os.W_OK | os.X_OK) and not dest.exists():
            raise CliError(
                f"{path}: cannot write {option}: no permission to create files in {dest.parent}"
            )
        if same(dest, Path(args.input)):
            raise CliError(f"{path}: {option} would overwrite the input recording")
        return dest

    def write(dest: Path, shown: str, write_to) -> None:
        """Write a regular file through a temporary one beside it, so that a failure
        leaves what was there; anything else (a device, a FIFO) is written in place."""
        if dest.exists() and not dest.is_file():
            tmp = None
        else:
            tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
        try:
            write_to(dest if tmp is None else tmp)
            if tmp is not None:
                os.replace(tmp, dest)
        except OSError as exc:
            raise CliError(f"{shown}: cannot write: {exc.strerror or exc}") from None
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    tmp.unlink(missing_ok=True)
        print(f"wrote {shown}", file=sys.stderr)

    out = target(args.out, "--out")
    plot = None if not args.plot else target(args.plot, "--plot")
    if plot is not None:
        from sinsd.plotting import PlottingUnavailableError, plot_magcal, require_matplotlib

        if same(plot, out):
            raise CliError(f"{args.plot}: --plot and --out must be different files")
        try:
            require_matplotlib()
        except PlottingUnavailableError as exc:
            raise CliError(f"--plot: {exc}") from None

    from sinsd.samples import MagSample

    rec, samples = _open_recording(args.input)
    mags = [s.mag_s_uT for s in samples if isinstance(s, MagSample)]
    _warn_truncated("calibrate", rec)
    if not mags:
        raise CliError(
            f"{args.input}: no magnetometer samples (IMU only); calibrate needs the "
            "field recorded while the sensor is turned through all orientations"
        )
    raw = np.array(mags)
    try:
        cal = magcal.fit_ellipsoid(raw)
    except magcal.MagCalError as exc:
        raise CliError(f"calibration refused: {exc}") from None
    report = _calibration_report(cal, raw)
    print(report, end="")
    write(out, args.out, lambda p: config.write_magcal(p, cal, note=f"fitted from {args.input}"))
    if plot is not None:
        write(plot, args.plot, lambda p: plot_magcal(raw, cal, p))
    return 0


def _calibration_report(cal, raw) -> str:
    """The quality report of a fitted calibration over its raw samples (µT)."""
    from sinsd.nav import magcal

    before = magcal.magnitude_spread(raw)
    after = magcal.magnitude_spread(cal.apply(raw))
    return (
        f"samples            {cal.samples}\n"
        f"hard iron (µT)     [{', '.join(f'{v:.3f}' for v in cal.hard_iron_uT)}]\n"
        f"soft iron          "
        + "\n                   ".join(
            "[" + ", ".join(f"{v:+.5f}" for v in r) + "]" for r in cal.soft_iron
        )
        + "\n"
        f"radius (µT)        {cal.radius_uT:.3f}\n"
        f"rms residual       {cal.rms_residual_uT:.3f} µT ({cal.rms_residual_pct:.2f} %)\n"
        f"coverage           {100 * cal.coverage:.0f} % of directions\n"
        f"condition          {cal.condition:.3f}\n"
        f"|m| std raw → cal  {before.std_uT:.3f} → {after.std_uT:.3f} µT "
        f"({before.std_pct:.2f} % → {after.std_pct:.2f} %)\n"
    )


def _calibrate_live(args: argparse.Namespace) -> int:
    import json

    from sinsd import client, config, livecal
    from sinsd.nav import magcal
    from sinsd.transport.session import default_prefix

    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration must be positive, got {args.duration:g}")
    if args.plot:
        raise CliError("--plot needs a recording; with --live, record and calibrate from it")
    prefix, connect = _client_target(args)
    prefix = prefix or default_prefix()
    where = ", ".join(connect or (client.DEFAULT_ENDPOINT,))
    title = f"calibrate --live {prefix} via {where}"
    with client.subscribe_mag(prefix, connect) as sub:

        def get(timeout_s: float):
            m = sub.get(timeout_s)
            return None if m is None else m.mag_s_uT

        live = livecal.collect(
            get, duration_s=args.duration, out=sys.stderr, title=title,
            tty=sys.stderr.isatty(),
        )  # fmt: skip
    raw = live.raw
    if len(raw) == 0:
        raise CliError(
            f"no magnetometer samples from {prefix} via {where}: is `sinsd run` running "
            "there with [daemon] publish_mag = true?"
        )
    try:
        cal = magcal.fit_ellipsoid(raw)
    except magcal.MagCalError as exc:
        if not (args.force and exc.calibration is not None):
            if exc.calibration is None:
                raise CliError(f"calibration refused: {exc} (nothing was fitted)") from None
            print(_calibration_report(exc.calibration, raw), end="")
            raise CliError(f"calibration refused: {exc} (--force sends it anyway)") from None
        cal = exc.calibration
        print(f"calibrate: warning: --force: {exc}", file=sys.stderr)
    print(_calibration_report(cal, raw), end="")
    if args.out:
        config.write_magcal(args.out, cal, note=f"fitted live from {prefix}")
        print(f"wrote {args.out}", file=sys.stderr)
    if args.no_send:
        return 0
    if not args.yes:
        if not sys.stdin.isatty():
            print("calibrate: not sent to the daemon (--yes sends without asking)", file=sys.stderr)
            return 0
        if input(f"send this calibration to {prefix}? [y/N] ").strip().lower() not in ("y", "yes"):
            print("calibrate: not sent", file=sys.stderr)
            return 0
    doc = config.calibration_document(cal.hard_iron_uT, cal.soft_iron)
    replies = client.query(
        "calibration", json.dumps(doc), prefix=prefix, connect=connect,
        control_socket=_control_socket(args),
    )  # fmt: skip
    if not replies:
        raise CliError(
            f"no daemon answered on {prefix}/@cfg/calibration (its control socket must be "
            "reachable from here: run this on the robot, as the daemon's user)"
        )
    ok, value = replies[0]
    if not ok:
        raise CliError(f"the daemon refused the calibration: {value}")
    source = value.get("source", "?") if isinstance(value, dict) else value
    print(f"calibrate: the daemon took the calibration ({source})", file=sys.stderr)
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from sinsd.daemon.simulate import simulate_to_csv
    from sinsd.sim.trajectory import SCENARIOS

    if args.scenario not in SCENARIOS:
        raise CliError(f"unknown scenario {args.scenario!r}; choose one of {', '.join(SCENARIOS)}")
    if not args.duration > 0:
        raise CliError(f"--duration must be positive, got {args.duration:g}")
    if args.truth is not None and args.truth == args.out:
        raise CliError("--truth and --out must be different files")
    out, close_out = _open_out(args.out)
    truth, close_truth = (None, False) if args.truth is None else _open_out(args.truth)
    try:
        summary = simulate_to_csv(
            args.scenario,
            args.duration,
            out,
            truth,
            seed=args.seed,
            imu_rate_hz=args.imu_rate,
            mag_rate_hz=None if args.mag_rate == 0 else args.mag_rate,
            imu_low_words=args.low_words,
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    finally:
        if close_out:
            out.close()
        if close_truth and truth is not None:
            truth.close()
    mag = (
        f"{summary.mag_rows} mag samples ({summary.mag_rate_hz:.0f} Hz)"
        if summary.mag_rate_hz is not None
        else "no magnetometer"
    )
    print(
        f"simulate: {args.scenario} {summary.sim_s:.1f} s: {summary.imu_rows} IMU samples "
        f"({summary.imu_rate_hz:g} Hz), {mag}, {summary.rows} rows; missed "
        f"{summary.imu_missed}, corrupt {summary.imu_corrupt}, lost edges "
        f"{summary.imu_lost_edges}; "
        f"{summary.elapsed_s:.2f} s elapsed "
        f"({summary.sim_s / max(summary.elapsed_s, 1e-9):.0f}x real time)",
        file=sys.stderr,
    )
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    import logging

    from sinsd import daemon

    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration must be positive, got {args.duration:g}")
    if args.sim and args.sim not in SCENARIO_NAMES:
        raise CliError(f"unknown scenario {args.sim!r}; choose one of {', '.join(SCENARIO_NAMES)}")
    if args.inject is not None and args.sim is None:
        raise CliError("--inject needs --sim: faults are injected by the simulated world")
    logging.basicConfig(
        level=logging.INFO, format="sinsd: %(levelname)s: %(message)s", stream=sys.stderr
    )
    return daemon.run(
        args.config,
        sim=args.sim is not None,
        scenario=args.sim or None,
        duration_s=args.duration,
        inject=args.inject,
    )


def _client_target(args: argparse.Namespace) -> tuple[str | None, tuple[str, ...] | None]:
    """(prefix, connect endpoints) from --prefix/--connect, else from --config."""
    prefix, connect = args.prefix, tuple(args.connect) if args.connect else None
    if args.config:
        from sinsd import config

        cfg = config.load(args.config)
        prefix = prefix or cfg.zenoh.prefix or None
        connect = connect or config.client_endpoints(cfg)
    return prefix, connect


def _control_socket(args: argparse.Namespace) -> str | None:
    """The daemon's control socket as its --config names it (None: the default places)."""
    if not args.config:
        return None
    from sinsd import config

    return config.load(args.config).zenoh.control_socket or None


def _flag_names(flags: int) -> str:
    from sinsd.samples import NavFlags

    names = [f.name for f in NavFlags if f and f.name and flags & f]
    return "|".join(names) if names else "NONE"


def cmd_echo(args: argparse.Namespace) -> int:
    from sinsd import client
    from sinsd.transport.session import Keys, default_prefix

    prefix, connect = _client_target(args)
    key = Keys(prefix or default_prefix()).pose
    where = ", ".join(connect or (client.DEFAULT_ENDPOINT,))
    print(f"echo: {key} via {where}", file=sys.stderr)
    n = 0
    t_end = None if args.duration is None else time.monotonic() + args.duration
    window: list[int] = []  # receive times of the last second, for the rate
    last_print = 0.0
    warned = False
    with client.subscribe_poses(prefix, connect) as poses:
        while args.count is None or n < args.count:
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            pose = poses.get(0.5 if t_end is None else min(0.5, t_end - now))
            if pose is None:
                if n == 0 and not warned and now > last_print + 5.0 and last_print:
                    print(
                        f"echo: no poses yet on {key} via {where}: is `sinsd run` running "
                        "there (see --prefix, --connect)?",
                        file=sys.stderr,
                    )
                    warned = True
                last_print = last_print or now
                continue
            n += 1
            t_rx = time.monotonic_ns()
            window.append(t_rx)
            while window and window[0] < t_rx - 1_000_000_000:
                window.pop(0)
            if not args.all and now - last_print < 1.0 / args.print_rate:
                continue
            last_print = now
            q, p, v = pose.q_nb, pose.p_n_m, pose.v_n_m_s
            print(
                f"seq {pose.seq:>8}  t {pose.t_ns * 1e-9:12.6f} s  "
                f"q [{q[0]:+.4f} {q[1]:+.4f} {q[2]:+.4f} {q[3]:+.4f}]  "
                f"p [{p[0]:+8.3f} {p[1]:+8.3f} {p[2]:+8.3f}] m  "
                f"v [{v[0]:+6.3f} {v[1]:+6.3f} {v[2]:+6.3f}] m/s  "
                f"{len(window):4d} Hz  {_flag_names(pose.flags)}",
                flush=True,
            )
        gaps, dropped = poses.gaps, poses.dropped
    print(f"echo: {n} poses, {gaps} missing (sequence gaps), {dropped} dropped", file=sys.stderr)
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    import signal
    import threading

    from sinsd import client, record
    from sinsd.transport.session import default_prefix

    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration must be positive, got {args.duration:g}")
    out = Path(args.out)
    if out.is_dir() or not out.parent.is_dir():
        raise CliError(f"{args.out}: --out must be a file in an existing folder")
    prefix, connect = _client_target(args)
    prefix = prefix or default_prefix()

    socket_path = _control_socket(args)

    def fetch(name: str):
        replies = client.query(
            name, prefix=prefix, connect=connect, timeout_s=2.0, control_socket=socket_path
        )
        for ok, value in replies:
            if ok:
                return value
        return None

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    where = ", ".join(connect or (client.DEFAULT_ENDPOINT,))
    print(f"record: {prefix}/* via {where} → {out} (Ctrl-C stops)", file=sys.stderr)

    def progress(r: record.ZenohRecording) -> None:
        c = r.counts
        print(
            f"\rrecord: imu {c['imu']}  mag {c['mag']}  pose {c['pose']}  status "
            f"{c['status']}  gaps {sum(r.gaps.values())}",
            end="",
            file=sys.stderr,
            flush=True,
        )

    result = record.record_zenoh(
        out,
        prefix=prefix,
        connect=connect,
        duration_s=args.duration,
        stop=stop,
        fetch=fetch,
        **({"compression": args.compression} if args.compression else {}),
        ros_messages=not args.no_ros_messages,
        on_progress=progress if sys.stderr.isatty() else None,
    )
    c, g = result.counts, result.gaps
    if result.config_note:
        print(f"\nrecord: warning: {result.config_note}", file=sys.stderr)
    print(
        f"\nrecord: wrote {out}: {c['imu']} IMU, {c['mag']} field samples, {c['pose']} poses, "
        f"{c['status']} status; missing by sequence: imu {g['imu']}, mag {g['mag']}, "
        f"pose {g['pose']}; malformed {result.malformed}",
        file=sys.stderr,
    )
    if c["imu"] == 0:
        print(
            f"record: no IMU samples arrived: is `sinsd run` running under {prefix} with "
            "[daemon] publish_imu = true?",
            file=sys.stderr,
        )
        return 1
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from sinsd import mcapfile
    from sinsd.recording import PoseCsvWriter, SensorCsvSink

    if not args.csv and not args.poses:
        raise CliError("nothing to export: give --csv and/or --poses")
    if not mcapfile.is_mcap(args.input):
        raise CliError(f"{args.input}: not an MCAP file (export reads sinsd recordings)")
    rec = mcapfile.read(args.input)
    if args.csv:
        out, close = _open_out(args.csv)
        try:
            # Field samples are stamped at the middle of their measurement and read after
            # newer IMU samples: held a second so the CSV is in time order.
            sink = SensorCsvSink(out, hold_ns=1_000_000_000)
            for smp in rec.samples():
                (sink.imu if hasattr(smp, "f_s_m_s2") else sink.mag)(smp)
            sink.close()
        finally:
            if close:
                out.close()
        print(f"export: {sink.rows} rows to {args.csv}", file=sys.stderr)
    if args.poses:
        out, close = _open_out(args.poses)
        n = 0
        try:
            w = PoseCsvWriter(out)
            for pose in rec.poses():
                w.write(pose)
                n += 1
        finally:
            if close:
                out.close()
        print(f"export: {n} poses to {args.poses}", file=sys.stderr)
    _warn_truncated("export", rec)
    return 0


def _track_from_mcap(path: str):
    """A recording's poses with the measured specific force in the nav frame at each."""
    import numpy as np

    from sinsd import mcapfile
    from sinsd.config import ConfigError
    from sinsd.plotting import Track
    from sinsd.record import recorded_config
    from sinsd.samples import ImuSample

    rec = mcapfile.read(path)
    try:
        C_bs = np.asarray(recorded_config(rec).navigation.C_bs_imu, dtype=float)
    except ConfigError:
        C_bs = np.eye(3)
        print("plot: no recorded configuration: IMU mounting taken as identity", file=sys.stderr)
    f_by_t = {s.t_ns: s.f_s_m_s2 for s in rec.samples() if isinstance(s, ImuSample)}
    poses = list(rec.poses())
    _warn_truncated("plot", rec)
    if len(poses) < 2:
        raise CliError(f"{path}: {len(poses)} poses recorded; a plot needs at least 2")
    t_ns = np.array([p.t_ns for p in poses])
    q = np.array([p.q_nb for p in poses])
    f_s = np.array([f_by_t.get(p.t_ns, (np.nan,) * 3) for p in poses])
    from sinsd.plotting import dcm

    f_n = np.einsum("nij,nj->ni", dcm(q), f_s @ C_bs.T)
    return Track(
        t_s=t_ns / 1e9,
        q_nb=q,
        p_n_m=np.array([p.p_n_m for p in poses]),
        v_n_m_s=np.array([p.v_n_m_s for p in poses]),
        flags=np.array([p.flags for p in poses]),
        f_n_m_s2=f_n if np.isfinite(f_n).all() else None,
        source=Path(path).name,
    )


def cmd_plot(args: argparse.Namespace) -> int:
    import numpy as np

    from sinsd import mcapfile
    from sinsd.plotting import (
        PlottingUnavailableError,
        Track,
        plot_attitude,
        plot_motion,
        plot_track,
        require_matplotlib,
    )
    from sinsd.recording import read_pose_csv
    from sinsd.samples import NavFlags

    try:
        require_matplotlib()
    except PlottingUnavailableError as exc:
        raise CliError(str(exc)) from None
    if mcapfile.is_mcap(args.input):
        track = _track_from_mcap(args.input)
    else:
        table = read_pose_csv(args.input)
        if len(table.t_s) < 2:
            raise CliError(f"{args.input}: {len(table.t_s)} poses; a plot needs at least 2")
        flags = table.extra.get("flags", np.zeros(len(table.t_s)))
        track = Track(table.t_s, table.q_nb, table.p_n_m, table.v_n_m_s, flags,
                      source=Path(args.input).name)  # fmt: skip
    prefix = args.out or str(Path(args.input).with_suffix(""))
    if Path(prefix).is_dir():
        prefix = str(Path(prefix) / Path(args.input).stem)
    if not Path(prefix).parent.is_dir():
        raise CliError(f"{prefix}: --out must be in an existing folder")
    for name, draw in (
        ("attitude", plot_attitude),
        ("track", plot_track),
        ("motion", lambda t, p: plot_motion(t, p, int(NavFlags.AT_REST))),
    ):
        out = draw(track, f"{prefix}-{name}.png")
        print(f"wrote {out}", file=sys.stderr)
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    import json

    from sinsd import client
    from sinsd.transport.session import Keys, default_prefix

    prefix, connect = _client_target(args)
    st = client.query_status(prefix, connect, args.timeout)
    if st is None:
        key = Keys(prefix or default_prefix()).status
        where = ", ".join(connect or (client.DEFAULT_ENDPOINT,))
        print(
            f"sinsd status: no daemon answered on {key} via {where} within {args.timeout:g} s; "
            "is `sinsd run` running, with this --prefix and --connect?",
            file=sys.stderr,
        )
        return 1
    if args.json:
        print(json.dumps(st.to_dict(), indent=2))
        return 0
    r, imu, lat, mag, g = st.rates_hz, st.imu, st.latency_us, st.mag, st.gating

    def num(v: float | None, fmt: str = ".0f") -> str:
        return "-" if v is None else format(v, fmt)

    lines = [
        f"{st.prefix}: {st.state}, up {st.uptime_s:.0f} s, {st.sensors}",
        f"  rates      imu {r.imu:.1f} Hz (nominal {r.imu_nominal:g}), mag "
        f"{r.mag:.1f} Hz, pose {r.pose:.1f} Hz",
        f"  imu        {imu.samples} samples, {imu.missed} missed, {imu.corrupt} "
        f"corrupt, {imu.lost_edges} lost edges, {imu.bus_errors} bus errors, "
        f"{imu.duplicate + imu.out_of_order} out of order, {imu.time_gaps} time gaps, "
        f"{imu.loop_stalls} loop stalls",
    ]
    w = st.window_10s
    lines.append(
        f"  last {w.span_s:.0f} s  imu {w.imu_hz:.1f} Hz, mag {w.mag_hz:.1f} Hz, missed "
        f"{w.imu_missed}, corrupt {w.imu_corrupt}, bus errors {w.imu_bus_errors + w.mag_bus_errors}"
        f", gaps {w.time_gaps}, stalls {w.loop_stalls}"
    )
    lines += [f"  problem    {r}" for r in st.reasons]
    if mag is not None:
        lines.append(
            f"  mag        {mag.samples} samples ({mag.mode}), "
            f"{mag.duplicate + mag.out_of_order} out of order, {mag.bus_errors} bus "
            f"errors, time ±{num(mag.t_sigma_us_mean)} µs (max {num(mag.t_sigma_us_max)})"
        )
    lines += [
        f"  gating     acc rejected {num(g.acc_rejected, '.1%')}, mag applied "
        f"{num(g.mag_applied, '.1%')}, rejected {num(g.mag_rejected, '.1%')}, stale "
        f"{num(g.mag_stale, '.1%')}",
        f"  latency    p50 {num(lat.p50)} µs, p99 {num(lat.p99)} µs, max "
        f"{num(lat.max)} µs (edge to publication)",
        f"  flags      {_flag_names(st.flags)}",
        f"  calibration {st.calibration.source}",
    ]
    rec = st.recording
    if rec is not None:
        state = f"stopped: {rec.failed}" if rec.failed else f"{rec.bytes / 1e6:.1f} MB"
        lines.append(f"  recording  {rec.file} ({state}; file {rec.files})")
    print("\n".join(lines))
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    """``config show``: the overrides and calibration set over Zenoh and persisted in the
    state directory; ``config clear``: remove them (the daemon may be stopped)."""
    from sinsd import config
    from sinsd.daemon.control import MAGCAL_FILE, OVERRIDES_FILE

    cfg = config.load(args.config)
    base = Path(args.state_directory) if args.state_directory else config.state_directory(cfg)
    state = base / "sim" if args.sim else base
    overrides, magcal = state / OVERRIDES_FILE, state / MAGCAL_FILE
    if args.action == "show":
        for path, what in ((overrides, "overrides"), (magcal, "calibration")):
            try:
                text = path.read_text(encoding="utf-8")
            except FileNotFoundError:
                print(f"# {what}: none ({path} does not exist)")
                continue
            except (OSError, UnicodeDecodeError) as exc:
                raise CliError(f"{path}: cannot read: {getattr(exc, 'strerror', exc)}") from None
            print(f"# {what}: {path}\n{text.rstrip()}")
        sim = base / "sim"
        if not args.sim and any((sim / f).exists() for f in (OVERRIDES_FILE, MAGCAL_FILE)):
            print(f"# `sinsd run --sim` keeps its own in {sim}: add --sim to see them")
        print(
            f"# these win over {cfg.source}; `sinsd config clear` removes the overrides, "
            "--calibration the calibration too",
            file=sys.stderr,
        )
        return 0
    targets = [p for p in ((overrides, magcal) if args.calibration else (overrides,)) if p.exists()]
    if not targets:
        what = "overrides or calibration" if args.calibration else "overrides"
        print(f"config clear: no persisted {what} in {state}", file=sys.stderr)
        return 0
    names = ", ".join(map(str, targets))
    if not args.yes:
        if not sys.stdin.isatty():
            raise CliError(f"would remove {names}: add --yes (no terminal to ask)")
        answer = input(f"remove {names}? [y/N] ").strip().lower()
        if answer not in ("y", "yes"):
            print("config clear: nothing removed", file=sys.stderr)
            return 1
    for path in targets:
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise CliError(f"{path}: cannot remove: {exc.strerror}") from None
        print(f"removed {path}", file=sys.stderr)
    print(
        "config clear: a running sinsd keeps the values it has until it restarts "
        "(`sudo systemctl restart sinsd` for the service, or stop and start `sinsd run`); "
        "its next set over Zenoh starts from the files as they are now",
        file=sys.stderr,
    )
    return 0


SCENARIO_NAMES = ("static", "chair", "tumble", "handheld")
"""As ``sinsd.sim.trajectory.SCENARIOS`` (checked by a test): building the parser imports
no numpy."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sinsd", description="Strapdown inertial navigation daemon (ADIS16470 + RM3100)."
    )
    p.add_argument("--version", action="version", version=f"sinsd {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def client_options(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--prefix", help="key prefix of the daemon (default sinsd/<hostname>)")
        sp.add_argument(
            "--connect",
            action="append",
            metavar="ENDPOINT",
            help="zenoh endpoint to connect to (default tcp/127.0.0.1:7447; repeatable)",
        )
        sp.add_argument(
            "--config", help="take the prefix and endpoints from the daemon's sinsd.toml"
        )

    r = sub.add_parser(
        "replay",
        help="run the navigator over a sensor CSV or an MCAP recording",
        description="Run the navigator offline, as fast as it can, over a "
        "sensor CSV or an MCAP recording; one pose row per IMU sample. A recording is "
        "replayed with the configuration and calibration it was recorded with, unless "
        "--config is given.",
    )
    r.add_argument("input", help="sensor CSV (DESIGN §4 format) or MCAP recording")
    r.add_argument(
        "--config",
        help="sinsd.toml (default: the recording's own configuration, else built-in defaults)",
    )
    r.add_argument("--out", help="pose CSV to write (default: standard output)")
    r.add_argument("--calibration", help="magnetometer calibration TOML (overrides the config's)")
    r.add_argument(
        "--truth",
        help="truth CSV (from `sinsd simulate --truth`): report the attitude error against it",
    )
    r.add_argument(
        "--strict",
        action="store_true",
        help="exit 2 if the input has any time gap or duplicate or out-of-order sample",
    )
    r.set_defaults(func=cmd_replay)

    c = sub.add_parser(
        "calibrate",
        help="fit the magnetometer calibration",
        description="Fit hard and soft iron (ellipsoid fit) to the "
        "magnetometer samples of a sensor CSV or MCAP recording made while turning the "
        "sensor through all orientations.",
    )
    c.add_argument(
        "input", nargs="?", help="sensor CSV or MCAP recording with magnetometer samples"
    )
    c.add_argument("--out", help="calibration TOML to write (required with a recording)")
    c.add_argument("--plot", help="also write a PNG of raw vs calibrated samples")
    c.add_argument(
        "--live",
        action="store_true",
        help="collect from a running daemon's field stream while the robot is turned, "
        "with a live coverage map; then fit and send the calibration to the daemon",
    )
    c.add_argument("--duration", type=float, metavar="S", help="--live: collect S seconds")
    c.add_argument("--yes", action="store_true", help="--live: send without asking")
    c.add_argument(
        "--force", action="store_true", help="--live: send a fit outside the quality bounds"
    )
    c.add_argument("--no-send", action="store_true", help="--live: fit and report only (and --out)")
    client_options(c)
    c.set_defaults(func=cmd_calibrate)

    sim = sub.add_parser(
        "simulate",
        help="write a sensor CSV (and truth) from a simulated scenario",
        description="Run a scenario on the simulated clock, as fast as possible, and read "
        "the emulated ADIS16470 and RM3100 through the real drivers, so the sensor CSV "
        "carries the chips' quantisation and timing. The truth CSV has one row per IMU "
        "sample (ENU nav frame, body = chip axes). The magnetometer has a representative "
        "hard and soft iron: calibrate with a `tumble` run.",
    )
    sim.add_argument("scenario", metavar="SCENARIO", help=f"one of {', '.join(SCENARIO_NAMES)}")
    sim.add_argument(
        "--duration", type=float, required=True, metavar="S", help="scenario length, s"
    )
    sim.add_argument("--out", required=True, help="sensor CSV to write ('-': standard output)")
    sim.add_argument("--truth", help="truth CSV to write, one row per IMU sample")
    sim.add_argument("--seed", type=int, default=0, help="scenario and sensor seed (default 0)")
    sim.add_argument(
        "--imu-rate",
        type=float,
        default=200.0,
        metavar="HZ",
        help="IMU output rate, 2000/(DEC_RATE+1) nearest (default 200)",
    )
    sim.add_argument(
        "--mag-rate",
        type=float,
        default=100.0,
        metavar="HZ",
        help="magnetometer rate, rounded up to a TMRC rate (default 100, giving 146; "
        "0: no magnetometer)",
    )
    sim.add_argument(
        "--low-words",
        action="store_true",
        help="also read the *_LOW registers: 32-bit gyro and accelerometer (up to 1000 Hz)",
    )
    sim.set_defaults(func=cmd_simulate)

    run = sub.add_parser(
        "run",
        help="the daemon: sample, navigate, publish over Zenoh",
        description="Run the daemon: read the ADIS16470 and RM3100 at their data-ready edges, "
        "run the navigator, publish poses, samples and status over Zenoh. With --sim it runs "
        "on emulated chips in a real-time simulated world and needs no hardware and no "
        "configuration. Stops on SIGTERM/SIGINT (exit 0).",
    )
    run.add_argument("--config", help="sinsd.toml (default: built-in defaults)")
    run.add_argument(
        "--sim",
        nargs="?",
        const="",
        metavar="SCENARIO",
        help=f"simulated hardware; SCENARIO one of {', '.join(SCENARIO_NAMES)} "
        "(default: [sim] scenario, chair)",
    )
    run.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    run.add_argument(
        "--inject",
        metavar="SPEC",
        help="with --sim: faults the simulated world injects, comma-separated name=value, "
        "e.g. checksum=0.01,drdy_miss=0.001,mag_spi_error=0.002,imu_dead=30+2 (sets [sim] "
        "inject; see systemd/sinsd.toml for every name)",
    )
    run.set_defaults(func=cmd_run)

    e = sub.add_parser(
        "echo",
        help="print the poses a running daemon publishes",
        description="Subscribe to a daemon's poses and print them with their rate.",
    )
    client_options(e)
    e.add_argument("--count", type=int, metavar="N", help="exit after N poses")
    e.add_argument("--duration", type=float, metavar="S", help="exit after S seconds")
    e.add_argument(
        "--print-rate", type=float, default=10.0, metavar="HZ", help="lines per second (10)"
    )
    e.add_argument("--all", action="store_true", help="print every pose")
    e.set_defaults(func=cmd_echo)

    rc = sub.add_parser(
        "record",
        help="record a running daemon to MCAP",
        description="Subscribe to a running daemon's samples, poses and status and write "
        "them to MCAP as ROS 2 messages (sensor_msgs/Imu, sensor_msgs/MagneticField, "
        "nav_msgs/Odometry and sinsd's raw records), with its configuration and "
        "calibration as metadata. Chunks are flushed every second: a recorder that is "
        "killed loses at most the last one. Stops on Ctrl-C, SIGTERM or --duration.",
    )
    client_options(rc)
    rc.add_argument("--out", required=True, help="MCAP file to write")
    rc.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    rc.add_argument("--compression", choices=("zstd", "lz4", "none"),
                    help="chunk compression (default: as [record] compression)")  # fmt: skip
    rc.add_argument(
        "--no-ros-messages",
        action="store_true",
        help="only sinsd's own records (no sensor_msgs/Imu, MagneticField, Odometry)",
    )
    rc.set_defaults(func=cmd_record)

    ex = sub.add_parser(
        "export",
        help="write a recording's samples or poses as CSV",
        description="Read an MCAP recording and write its samples as a sensor CSV "
        "(DESIGN §4) and/or its recorded poses as a pose CSV.",
    )
    ex.add_argument("input", help="MCAP recording (sinsd record, or [record] of sinsd run)")
    ex.add_argument("--csv", metavar="FILE", help="sensor CSV to write ('-': standard output)")
    ex.add_argument("--poses", metavar="FILE", help="pose CSV of the recorded poses")
    ex.set_defaults(func=cmd_export)

    pl = sub.add_parser(
        "plot",
        help="draw a run's attitude, track and motion",
        description="Draw a recording (MCAP) or a pose CSV as the article's figures: "
        "attitude as quaternion and DCM over time, the track in 2-D and 3-D, and the "
        "acceleration and velocity before and after the rules (before needs the raw "
        "samples of a recording). Needs matplotlib (pip install 'sinsd[plot]').",
    )
    pl.add_argument("input", help="MCAP recording or pose CSV (sinsd replay --out)")
    pl.add_argument(
        "--out",
        metavar="PREFIX",
        help="write PREFIX-attitude.png, -track.png, -motion.png (a folder: its "
        "<input name>-...; default: beside the input)",
    )
    pl.set_defaults(func=cmd_plot)

    st = sub.add_parser(
        "status",
        help="query a running daemon's health",
        description="Query a daemon's status; exit 1 when none answers.",
    )
    client_options(st)
    st.add_argument("--timeout", type=float, default=2.0, metavar="S", help="wait (2 s)")
    st.add_argument("--json", action="store_true", help="print the raw status JSON")
    st.set_defaults(func=cmd_status)

    cf = sub.add_parser(
        "config",
        help="show or clear the overrides and calibration set over Zenoh",
        description="What a running daemon was told over Zenoh persists in its state "
        "directory (overrides.toml, magcal.toml) and wins over the configuration file at "
        "every start. `show` prints those files, `clear` removes them; neither needs the "
        "daemon running.",
    )
    cf.add_argument("action", choices=("show", "clear"), help="show or clear")
    cf.add_argument("--config", help="the daemon's sinsd.toml (for [daemon] state_directory)")
    cf.add_argument(
        "--state-directory",
        metavar="DIR",
        help="the daemon's state directory (default: [daemon] state_directory, else "
        "$STATE_DIRECTORY, $XDG_STATE_HOME/sinsd or ~/.local/state/sinsd; the service's "
        "is /var/lib/sinsd)",
    )
    cf.add_argument("--sim", action="store_true", help="the files of `sinsd run --sim`")
    cf.add_argument("--calibration", action="store_true", help="clear: remove the calibration too")
    cf.add_argument("--yes", action="store_true", help="clear: do not ask")
    cf.set_defaults(func=cmd_config)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from sinsd.config import ConfigError
    from sinsd.recording import RecordingError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (CliError, ConfigError, RecordingError) as exc:
        print(f"sinsd {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except OSError as exc:
        # Files the offline commands read or write are the user's input: exit 2, no
        # traceback. The daemon's OSErrors are hardware or transport (exit 1, its own).
        if args.command not in ("replay", "calibrate", "simulate", "export", "record", "plot"):
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"sinsd {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
