"""The command line's arguments: the parser that says one line, the case flags
(``--M``, ``--theta``, ``--W``, ``--cells``, ``--model``, ``--ramp``, ``--schedule``), the
checks of numbers and output paths done before any work, and the exit codes.
``cli`` builds the commands on these."""
from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys

from .case import CaseError, case_from_overrides, load_case

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
EXIT_INTERRUPTED = 130   # SIGINT or SIGTERM, as a shell reports Ctrl-C (128 + 2)


class UsageError(Exception):
    pass


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        raise UsageError(f"{message} (see '{self.prog} --help')")


# Command-line flags that override fields of the case file: (field, kind, help, metavar).
CASE_FLAGS = {
    "M": ("case.mass_holdup", float, "mass hold-up M, units rho_p d, >= 1", "M"),
    "theta": ("case.inclination_deg", float, "inclination theta in degrees", "DEG"),
    "W": ("case.wall_spacing", float, "sidewall spacing W in diameters, >= 2", "W"),
    "cells": ("numerics.cells", int, "number of mass cells", "N"),
}


def warn_small_angle(theta_deg, name="theta") -> None:
    """An inclination below one degree is most likely radians given by mistake."""
    if 0.0 < theta_deg < 1.0:
        print(f"warning: {name} = {theta_deg:g} is in degrees ({theta_deg:g} deg, not"
              f" {math.degrees(theta_deg):.4g} deg as radians would be)", file=sys.stderr)


def parse_number(text: str, kind, field: str):
    try:
        value = float(text)
    except ValueError:
        raise CaseError(f"{field} = {text!r} must be a number") from None
    if kind is int:
        if not value.is_integer():
            raise CaseError(f"{field} = {text} must be an integer")
        return int(value)
    return value


def add_case_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("case", nargs="?", help="case file (TOML); optional if --M --theta --W")
    for flag, (field, _kind, text, metavar) in CASE_FLAGS.items():
        parser.add_argument(f"--{flag}", metavar=metavar, help=f"override {field} ({text})")
    parser.add_argument("--model", action="append", metavar="KEY=VALUE",
                        help="set a [model] option or parameter, e.g. --model top=fixed_load"
                             " (repeatable; docs/model_options.md)")


def model_overrides(items) -> dict:
    """``--model KEY=VALUE`` flags as case overrides ``model.KEY``: numbers as numbers,
    names as strings; the case's validation checks them."""
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise CaseError(f"--model {item!r} must be KEY=VALUE, e.g. --model top=fixed_load")
        try:
            out[f"model.{key.strip()}"] = float(value)
        except ValueError:
            out[f"model.{key.strip()}"] = value.strip()
    return out


def slope_schedule(args) -> list | None:
    """``--ramp FROM:TO:RATE`` or ``--schedule t0:theta0,t1:theta1,...`` as a slope
    schedule [[t, theta], ...] (None without either); the case validates the angles."""
    if getattr(args, "ramp", None):
        parts = args.ramp.split(":")
        if len(parts) != 3:
            raise UsageError(f"--ramp {args.ramp!r} must be FROM:TO:RATE (degrees, degrees,"
                             " degrees per time unit), e.g. --ramp 30:18:0.01")
        a, b = (parse_number(x, float, "--ramp angle") for x in parts[:2])
        rate = parse_number(parts[2], float, "--ramp rate")
        if not rate > 0.0 or not math.isfinite(rate):
            raise UsageError(f"--ramp rate = {parts[2]} is outside (0, inf) (degrees per time unit)")
        if a == b:
            raise UsageError(f"--ramp {args.ramp}: FROM and TO are the same angle; use --theta")
        return [[0.0, a], [abs(b - a) / rate, b]]
    if getattr(args, "schedule", None):
        points = []
        for item in args.schedule.split(","):
            t, sep, th = item.partition(":")
            if not sep:
                raise UsageError(f"--schedule item {item!r} must be t:theta, e.g. --schedule"
                                 " 0:30,100:30,1300:18")
            points.append([parse_number(t, float, "--schedule time"),
                           parse_number(th, float, "--schedule angle")])
        return points
    return None


def case_from_args(args):
    if not args.case and all(getattr(args, f, None) is None
                             for f in ("M", "theta", "W", "ramp", "schedule")):
        raise UsageError(f"ekt {args.command} needs a case file (CASE.toml) or --M, --theta"
                         " and --W")
    overrides = {}
    for flag, (field, kind, _text, _metavar) in CASE_FLAGS.items():
        value = getattr(args, flag)
        if value is not None:
            overrides[field] = parse_number(value, kind, field)
    overrides.update(model_overrides(getattr(args, "model", None)))
    schedule = slope_schedule(args)
    if schedule is not None:
        if args.theta is not None:
            raise UsageError("--theta and --ramp/--schedule both set the slope; give one")
        overrides["case.inclination_deg"] = schedule
    case = load_case(args.case, overrides) if args.case else case_from_overrides(overrides)
    warn_small_angle(case.theta_deg)
    return case


@contextlib.contextmanager
def interrupts():
    """SIGTERM handled as SIGINT for the duration (both raise KeyboardInterrupt in the main
    thread, so that every command ends the same way: what it keeps written, one line, exit
    130); yields a callable naming the signal received.  The previous handlers come back on
    exit (``main`` is also called in-process, by the tests)."""
    from .files import INTERRUPT, RETRY_SECONDS

    received = ["SIGINT"]

    def raise_when_safe(frame):
        if _in_numba_callback(frame):
            # an exception raised in Python code that a compiled kernel calls back (Numba
            # unpickling a cached kernel's constants on its first call) comes out as a
            # SystemError, not as the interrupt: try again in 20 ms, once out of it
            signal.setitimer(signal.ITIMER_REAL, 0.02)
            return
        # and again later unless the package catches it first (files.interrupt_handled):
        # one raised inside a finalizer is dropped by Python
        signal.setitimer(signal.ITIMER_REAL, RETRY_SECONDS)
        raise KeyboardInterrupt

    def on_signal(signum, frame):
        received[0] = signal.Signals(signum).name
        INTERRUPT["pending"] = True
        raise_when_safe(frame)

    def on_alarm(_signum, frame):
        if INTERRUPT["pending"]:
            raise_when_safe(frame)

    previous = {}
    for sig, handler in ((signal.SIGINT, on_signal), (signal.SIGTERM, on_signal),
                         (signal.SIGALRM, on_alarm)):
        with contextlib.suppress(ValueError):   # not the main thread: leave the handlers
            previous[sig] = signal.signal(sig, handler)
    try:
        yield lambda: received[0]
    finally:
        INTERRUPT["pending"] = False
        with contextlib.suppress(ValueError):
            signal.setitimer(signal.ITIMER_REAL, 0.0)    # no retry left pending
        for sig, handler in previous.items():
            signal.signal(sig, handler)


#: modules whose Python code a compiled kernel calls back into (the call's exceptions are
#: not propagated as themselves)
_NUMBA_CALLBACKS = ("numba.core.serialize",)


def _in_numba_callback(frame) -> bool:
    while frame is not None:
        if str(frame.f_globals.get("__name__", "")).startswith(_NUMBA_CALLBACKS):
            return True
        frame = frame.f_back
    return False


def compile_notice(*jobs, quiet=False) -> None:
    """One line on stderr before a run that compiles the kernels (a cold Numba cache), and
    every command's kernels compiled then: one notice per cache, whichever command is first."""
    from .warmup import notice_if_cold

    notice_if_cold(*jobs, quiet=quiet, compile_all=True)


def headless() -> None:
    """Select matplotlib's Agg backend before a command draws: its figures go to files, and
    a display (or its absence) must not matter.  Only the commands that draw call this, so
    that ``import ekt_transient`` and the other commands never import matplotlib."""
    import matplotlib

    matplotlib.use("Agg")


def checked_output(text, allowed, what="output"):
    """An output path checked before any work: known suffix, existing folder."""
    from pathlib import Path

    path = Path(text)
    if path.suffix.lower() not in allowed:
        raise UsageError(f"{what} {path} must end in {' or '.join(allowed)}")
    if str(path.parent) and not path.parent.is_dir():
        raise UsageError(f"output folder {path.parent} does not exist")
    return path


def output_path(args, allowed=(".npz", ".csv", ".nc")):
    """The -o path, checked before any work."""
    return checked_output(args.output, allowed)


def report_failure(exc) -> int:
    rep = getattr(exc, "report", {}) or {}
    per = rep.get("per_equation")
    detail = ""
    if per:
        detail = "; residual per equation: " + ", ".join(f"{k} {v:.2e}" for k, v in per.items())
    print(f"error: solver did not converge: {exc}{detail}", file=sys.stderr)
    return EXIT_FAILED


def parse_positive(text, name, kind=float):
    try:
        value = kind(float(text)) if kind is int else float(text)
    except ValueError:
        raise UsageError(f"{name} = {text!r} must be a number") from None
    if kind is int and float(text) != int(float(text)):
        raise UsageError(f"{name} = {text} must be an integer")
    if not (value > 0 and value < float("inf")):
        raise UsageError(f"{name} = {text} is outside (0, inf)")
    return value


def parse_angle(text, name):
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{name} = {text!r} must be a number in (0, 90)") from None
    if not 0.0 < value < 90.0:
        raise UsageError(f"{name} = {text} is outside (0, 90)")
    return value
