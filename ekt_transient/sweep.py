"""Parameter studies over grids of (M, theta, W): ``ekt sweep`` and :func:`sweep`.

The grid is cut into lines of theta at fixed (M, W).  A line is solved from its steepest
angle down, each state relaxed from the one above it (the DEM path: pour steep, lower the
slope; neighbours seed each other) where the top is dilute; near the end of the flowing
branch (a dense top, where a case can have more than one steady state) each case is
solved as ``ekt steady`` solves it (the state on the fast arm: docs/steady.md), and once
the flowing branch has ended the rest of the line is at rest.  Lines are independent:
they run on a local process pool (``workers``) or on a Dask distributed cluster
(``scheduler``).  Every finished line is written
atomically as a part file beside the output, so a killed sweep restarted with the same
command skips what is done; the parts are gathered into an ``xarray.Dataset`` (NetCDF)
or a CSV table with one row per case.

case -> lines (M, W) -> solve_line (routes.SteadySolve: the cold solve, or relaxed from
the neighbour) -> part files -> Dataset / CSV.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import signal
import time
import tomllib
from collections.abc import Callable, Collection
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import fileio
from ._typing import StrPath
from ._version import __version__
from .case import Case, Control, case_from_dict, dump_toml, upgrade_written
from .fileio import read_rows
from .io import (
    UNITS,
    Profile,
    ResultFileError,
    atomic_write_bytes,
    check_output_folder,
    interrupt_handled,
    read_table,
)
from .results import CONTROL_FIELDS, HEADLINE_FLAGS, HEADLINE_NUMBERS, HEADLINE_TEXT
from .routes import ARM_NU, SteadySolve

if TYPE_CHECKING:
    import xarray as xr

#: a sweep's columns beside the control parameters: the headline record's, the wall time
#: and the error of a case that failed
FLOATS = HEADLINE_NUMBERS + ("wall_time",)
FLAGS = HEADLINE_FLAGS
STRINGS = HEADLINE_TEXT + ("error",)
VARIABLES = FLOATS + FLAGS + STRINGS
NEIGHBOUR_DTAU0 = 1e3     # first pseudo-step from a neighbouring state
# fault injection for the restart test: SIGKILL the sweep after writing this many parts
KILL_AFTER_LINES = "EKT_KILL_AFTER_LINES"


class SweepError(ValueError):
    """A sweep that cannot be run as asked (bad list, foreign parts, missing extra)."""


def parse_values(text: str, name: str) -> list[float]:
    """A LIST of the command line: ``a,b,c`` or ``start:stop:step`` (stop included; a
    descending range has a negative step, ``30:20:-1``); the values sorted."""
    text = str(text).strip()
    try:
        if ":" in text:
            parts = [float(v) for v in text.split(":")]
            if len(parts) != 3 or not all(math.isfinite(v) for v in parts):
                raise ValueError
            start, stop, step = parts
            if step == 0.0:
                raise SweepError(f"{name} = {text}: the step of start:stop:step is 0")
            if (stop - start) * step < 0.0:
                a, b, c = (f"{v:g}" for v in (start, stop, -step))
                way = "descending" if stop < start else "ascending"
                raise SweepError(f"{name} = {text}: {way}: use {a}:{b}:{c}")
            count = int(math.floor((stop - start) / step + 1e-9)) + 1
            values = [start + k * step for k in range(count)]
        else:
            values = [float(v) for v in text.split(",") if v.strip()]
    except SweepError:
        raise
    except ValueError:
        raise SweepError(f"{name} = {text!r} must be comma-separated numbers or"
                         " start:stop:step") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise SweepError(f"{name} = {text!r} must be finite numbers")
    return sorted(set(round(v, 10) for v in values))


@dataclass(frozen=True)
class Line:
    """One line of the grid: fixed M and W, the angles from the steepest down."""
    M: float
    W: float
    thetas: tuple

    @property
    def key(self) -> str:
        return f"M{self.M!r}_W{self.W!r}"


def record_of(result: Profile, wall_time: float, M: float, theta: float, W: float) -> dict:
    """One row of the sweep: the result's headline record (``Profile.headline``) at the
    grid's (M, theta, W), its wall time, no error."""
    rec = dict(result.headline(), M=M, theta_deg=theta, W=W, wall_time=wall_time, error="")
    return rec


def failed_record(exc, wall_time, M, theta, W) -> dict:
    rec: dict[str, Any] = {k: math.nan for k in FLOATS}
    rec.update(M=M, theta_deg=theta, W=W, wall_time=wall_time, dense_top=False,
               outside_top_range=False, converged=False, regime="", route="",
               error=str(exc).splitlines()[0][:1000])
    return rec


def from_neighbour(previous: Profile, case: Case, cells: int) -> Profile | None:
    """The steady state of ``case`` relaxed from the neighbouring state ``previous`` (the
    next steeper angle of the line), on the column ``ekt steady`` uses for this case, with
    the same deposition rule; None when that relaxation does not converge or jams, or
    where the case may have more than one steady state (a top denser than
    ``routes.ARM_NU``): the cold solve then decides, as ``ekt steady`` does (the flow on
    the fast arm, or the column at rest), so that the sweep and ``ekt steady`` give the
    same state whatever the path."""
    # the neighbour is close: start near Newton (a long first pseudo-step)
    if previous.nu_h > ARM_NU:
        return None
    result = SteadySolve(case, cells).from_neighbour(previous, NEIGHBOUR_DTAU0)
    if result is None or result.nu_h > ARM_NU:
        return None
    return result


def solve_line(case_toml: str, line: Line, cells: int) -> list[dict]:
    """Solve one line (runs in a worker: the case travels as TOML text)."""
    base = case_from_dict(upgrade_written(tomllib.loads(case_toml)))
    records: list[dict] = []
    previous: Profile | None = None
    rest: Profile | None = None
    for theta in line.thetas:
        case = base.with_control(M=line.M, theta=theta, W=line.W)
        start = time.perf_counter()
        result: Profile | None
        try:
            if rest is not None:
                # below the end of this line's flowing branch: at rest as well
                result = SteadySolve(case, cells).at_rest(rest.stats["theta_stop"],
                                                          route=rest.route)
            else:
                result = from_neighbour(previous, case, cells) if previous is not None else None
                if result is None:
                    result = SteadySolve(case, cells).solve()
        except Exception as exc:   # noqa: BLE001 -- a case that fails is a row, not a crash
            if isinstance(exc.__cause__, KeyboardInterrupt):
                raise KeyboardInterrupt from None   # an interrupt inside a kernel's call
            records.append(failed_record(exc, time.perf_counter() - start, line.M, theta, line.W))
            continue
        records.append(record_of(result, time.perf_counter() - start, line.M, theta, line.W))
        if result.regime == "rest":
            rest = result
        else:   # an expanding column is no state to relax the next angle from
            previous = result if result.regime != "expanding" else None
    return records


def _solve_job(job: tuple) -> tuple[Line, list[dict]]:
    case_toml, line, cells = job
    return line, solve_line(case_toml, line, cells)


_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _worker_init() -> None:
    """A pool worker leaves interrupts to the parent: SIGINT (a Ctrl-C reaches the whole
    process group) is ignored, and SIGTERM (``Pool.terminate``) ends it at once with no
    Python handler, so no worker prints a traceback; then the signals blocked around the
    fork (:func:`start_pool`) are let through."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


def start_pool(workers: int):
    """A process pool of ``workers`` whose workers ignore interrupts (``_worker_init``).
    The signals are blocked while the workers are forked, so that none arrives between a
    worker's birth and its initializer (it would run the parent's handler there); the
    parent receives them once the pool is up."""
    import multiprocessing
    import sys

    # fork on Linux (the default there before Python 3.14): no server process to outlive
    # the sweep; elsewhere the platform's default
    ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else None)
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        pool = ctx.Pool(workers, initializer=_worker_init)
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
        raise
    try:
        # an interrupt that came while the workers were forked is raised here: the pool
        # is ended with it, not left to outlive the sweep
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
    except BaseException:
        pool.terminate()
        pool.join()
        raise
    return pool


# ------------------------------------------------------------------ the store
def fingerprint(case: Case, Ms: Collection[float], thetas: Collection[float], Ws: Collection[float],
                cells: int) -> str:
    # the case without its control parameters (placeholders, not validated: the grid is
    # what varies)
    text = json.dumps([dump_toml(replace(case, control=Control(1.0, 30.0, 1.0))),
                       sorted(map(float, Ms)), sorted(map(float, thetas)),
                       sorted(map(float, Ws)), int(cells), __version__])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class PartStore:
    """Finished lines as JSON files in ``OUTPUT.parts/``, each written atomically, and a
    manifest naming the sweep they belong to."""

    def __init__(self, output: Path, key: str):
        self.folder = Path(str(output) + ".parts")
        self.key = key

    def open(self, overwrite: bool = False) -> None:
        """Use the folder's parts if they are of this sweep; ``overwrite``: discard the
        parts of another sweep instead of refusing."""
        manifest = self.folder / "manifest.json"
        if manifest.exists():
            found = json.loads(manifest.read_text()).get("sweep")
            if found != self.key and overwrite:
                self.discard()
            elif found != self.key:
                raise SweepError(f"{self.folder} holds the parts of another sweep (different"
                                 " case, lists or cells); give --overwrite to discard them,"
                                 " or choose another output")
        if not manifest.exists():
            self.folder.mkdir(exist_ok=True)
            atomic_write_bytes(manifest, json.dumps({"sweep": self.key}).encode())

    def path(self, line: Line) -> Path:
        return self.folder / f"{line.key}.json"

    def done(self, line: Line) -> bool:
        return self.path(line).exists()

    def write(self, line: Line, records: list[dict]) -> None:
        atomic_write_bytes(self.path(line), json.dumps(records).encode())

    def read(self, line: Line) -> list[dict]:
        return json.loads(self.path(line).read_text())

    def discard(self) -> None:
        """Remove the folder: the manifest, the parts and left-over temporary files (only
        files this store writes; anything else in it is left, and so is the folder)."""
        if not self.folder.is_dir():
            return
        for path in self.folder.iterdir():
            if path.is_file() and (path.name == "manifest.json"
                                   or (path.name.endswith(".json") and path.name.startswith("M"))
                                   or path.name.endswith(".tmp.json")):
                path.unlink()
        with contextlib.suppress(OSError):    # not empty: someone else's files
            self.folder.rmdir()


def remove_parts(output: StrPath) -> None:
    """Remove ``OUTPUT.parts/`` (after the sweep's table has been written)."""
    PartStore(Path(output), "").discard()


# ------------------------------------------------------------------ running
@dataclass(frozen=True)
class SweepOptions:
    """How a sweep runs, beside its grid: ``workers`` lines solved in parallel on a local
    process pool, or the address of a Dask distributed ``scheduler``
    (``tcp://host:8786``) instead; ``progress(done_cases, total_cases)``; ``overwrite``:
    discard parts of another sweep in ``OUTPUT.parts/`` instead of refusing;
    ``keep_parts``: keep ``OUTPUT.parts/`` after the table is written (:func:`sweep`)."""
    workers: int = 1
    scheduler: str | None = None
    progress: Callable[[int, int], object] | None = None
    overwrite: bool = False
    keep_parts: bool = False


def run_sweep(case: Case, Ms: Collection[float], thetas: Collection[float], Ws: Collection[float],
              output: StrPath, cells: int | None = None,
              options: SweepOptions | None = None) -> list[dict]:
    """Solve every (M, theta, W) of the grid; returns one record per case (sorted by M,
    theta, W).  Finished lines are kept in ``OUTPUT.parts/``: a restart skips them (parts
    of another sweep there are refused, or discarded with ``options.overwrite``)."""
    o = options or SweepOptions()
    workers, scheduler, progress = o.workers, o.scheduler, o.progress
    cells = cells or case.numerics.cells
    lines = [Line(float(M), float(W), tuple(sorted(map(float, thetas), reverse=True)))
             for M in Ms for W in Ws]
    store = PartStore(Path(output), fingerprint(case, Ms, thetas, Ws, cells))
    store.open(o.overwrite)
    todo = [line for line in lines if not store.done(line)]
    done_cases = sum(len(line.thetas) for line in lines) - sum(len(line.thetas) for line in todo)
    if progress is not None:
        progress(done_cases, sum(len(line.thetas) for line in lines))
    case_toml = dump_toml(case)
    written = 0

    def finished(line, records):
        nonlocal done_cases, written
        store.write(line, records)
        written += 1
        done_cases += len(records)
        if progress is not None:
            progress(done_cases, sum(len(ln.thetas) for ln in lines))
        if os.environ.get(KILL_AFTER_LINES) == str(written):
            os.kill(os.getpid(), signal.SIGKILL)

    if scheduler:
        try:
            from distributed import Client
            from distributed import as_completed as dask_completed
        except ImportError:
            raise SweepError("--scheduler needs the cluster extra: pip install -e"
                             " \".[cluster]\"") from None
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"cannot reach the scheduler {scheduler}: {exc}") from None
        with client:
            jobs = {client.submit(solve_line, case_toml, line, cells, pure=False): line
                    for line in todo}
            for job in dask_completed(jobs):
                finished(jobs[job], job.result())
    elif workers > 1 and len(todo) > 1:
        pool = start_pool(min(workers, len(todo)))
        try:
            for line, records in pool.imap_unordered(_solve_job,
                                                     [(case_toml, ln, cells) for ln in todo]):
                finished(line, records)
            pool.close()
        except BaseException as exc:
            # an interrupt (or a worker's error): end the workers now, not after their
            # lines; the parts written so far stay, so the same command resumes
            if isinstance(exc, KeyboardInterrupt):
                interrupt_handled()      # it goes on up as it is
            pool.terminate()
            raise
        finally:
            pool.join()
    else:
        for line in todo:
            finished(line, solve_line(case_toml, line, cells))
    records = [rec for line in lines for rec in store.read(line)]
    records.sort(key=lambda r: (r["M"], r["theta_deg"], r["W"]))
    return records


# ------------------------------------------------------------------ outputs
def to_dataset(records: list[dict], case: Case, cells: int) -> xr.Dataset:
    """The records as an ``xarray.Dataset`` with dimensions (M, theta_deg, W)."""
    try:
        import xarray as xr
    except ImportError:
        raise SweepError("a sweep Dataset (and .nc output) needs xarray: pip install -e"
                         " \".[xarray]\"; or write -o sweep.csv") from None
    Ms = sorted({r["M"] for r in records})
    ths = sorted({r["theta_deg"] for r in records})
    Ws = sorted({r["W"] for r in records})
    shape = (len(Ms), len(ths), len(Ws))
    data = {k: np.full(shape, np.nan) for k in FLOATS}
    data.update({k: np.zeros(shape, dtype=np.int8) for k in FLAGS})
    data.update({k: np.full(shape, "", dtype=object) for k in STRINGS})
    for r in records:
        i, j, k = Ms.index(r["M"]), ths.index(r["theta_deg"]), Ws.index(r["W"])
        for key in VARIABLES:
            data[key][i, j, k] = r[key] if r[key] is not None else np.nan
    dims = ("M", "theta_deg", "W")
    variables = {}
    for key in VARIABLES:
        values = data[key].astype(str) if key in STRINGS else data[key]
        variables[key] = (dims, values, {"units": UNITS[key]} if key in UNITS else {})
    return xr.Dataset(variables,
                      coords={"M": ("M", Ms, {"units": "rho_p d"}),
                              "theta_deg": ("theta_deg", ths, {"units": "degree"}),
                              "W": ("W", Ws, {"units": "d"})},
                      attrs=attributes(case, cells))


COLUMNS = CONTROL_FIELDS + VARIABLES


def attributes(case: Case, cells: int) -> dict:
    """What a sweep's rows do not say (the Dataset's attributes, the CSV's sidecar)."""
    return {"title": "ekt_transient sweep", "case": case.name, "case_toml": dump_toml(case),
            "cells": int(cells), "version": __version__}


def read_sweep_table(path: StrPath) -> tuple[list[dict], dict]:
    """The records of a sweep table written by ``ekt sweep -o sweep.csv`` (columns
    ``COLUMNS``) and its metadata (the sidecar ``sweep.csv.json``: title, case,
    case_toml, cells, version; empty for a table written before sidecars); SweepError
    when it is not one."""
    path = Path(path)
    try:
        header, rows, meta = read_table(path, "sweep file")
    except ResultFileError as exc:
        raise SweepError(str(exc)) from None
    missing = [k for k in ("M", "theta_deg", "W", "regime") if k not in header]
    if missing:
        raise SweepError(f"{path} is not a sweep table written by ekt sweep (no column"
                         f" {', '.join(missing)})")
    try:
        records = read_rows(path, header, rows, "sweep file", text=STRINGS, flags=FLAGS)
    except ResultFileError as exc:
        raise SweepError(str(exc)) from None
    if not records:
        raise SweepError(f"sweep file {path} has no cases")
    for key in fileio.csv.TABLE_META:
        meta.pop(key, None)
    return records, meta


def read_sweep_csv(path: StrPath) -> list[dict]:
    """The records of a sweep table (:func:`read_sweep_table` without the metadata)."""
    return read_sweep_table(path)[0]


def table_dataset(records: list[dict], case: Case, cells: int) -> fileio.Dataset:
    """The records as the file layer's Dataset along ``case``: the table's columns."""
    ds = fileio.Dataset("sweep", attrs=attributes(case, cells))
    for k in COLUMNS:
        kind = str if k in STRINGS else bool if k in FLAGS else float
        ds.add(k, ("case",), np.array([r[k] for r in records], dtype=kind), UNITS.get(k, ""))
    return ds


def write_sweep(path: StrPath, records: list[dict], case: Case, cells: int) -> None:
    """Write a sweep's records through the file layer: a CSV table (with its sidecar) or,
    with xarray, NetCDF of dimensions (M, theta_deg, W) (:func:`to_dataset`)."""
    path = Path(path)
    check_output_folder(path)
    if path.suffix.lower() == ".csv":
        fileio.write(table_dataset(records, case, cells), path)
    elif path.suffix.lower() == ".nc":
        from .io import atomic_output

        ds = to_dataset(records, case, cells)
        with atomic_output(path) as tmp:
            ds.to_netcdf(tmp)
    else:
        raise ResultFileError(f"sweep output {path} must end in .nc or .csv")


def sweep(case: Case, M: Collection[float], theta: Collection[float], W: Collection[float],
          cells: int | None = None, output: StrPath | None = None,
          options: SweepOptions | None = None) -> xr.Dataset:
    """Solve the grid M x theta x W of ``case`` and return an ``xarray.Dataset``.

    Parameters
    ----------
    case : Case
        Material and numerics (its M, theta, W are replaced by the grid's).
    M, theta, W : sequence of float
        The grid (theta in degrees).
    cells : int, optional
        N (default the case's).
    output : str or Path, optional
        Where the finished lines are kept (``OUTPUT.parts/``, removed once the Dataset is
        written unless ``options.keep_parts``) and the Dataset written (.nc or .csv);
        default None: nothing is written, the parts go to a temporary folder.
    options : SweepOptions, optional
        Workers or a Dask scheduler, progress, overwrite, keep_parts.

    Returns
    -------
    xarray.Dataset
        Dimensions (M, theta_deg, W); variables delta, h, flux, u_top, s0, p0, nu_h, p_h,
        T_base, theta_stop, wall_time, dense_top, converged, regime, route, error.
    """
    import tempfile

    try:
        import xarray  # noqa: F401  (the Dataset is the result: fail before any work)
    except ImportError:
        raise SweepError("sweep() returns an xarray.Dataset: pip install -e \".[xarray]\"") from None
    cells = cells or case.numerics.cells
    with tempfile.TemporaryDirectory() as scratch:
        target = Path(output) if output is not None else Path(scratch) / "sweep.nc"
        records = run_sweep(case, list(M), list(theta), list(W), target, cells=cells,
                            options=options)
        if output is not None:
            write_sweep(target, records, case, cells)
            if not (options and options.keep_parts):
                remove_parts(target)
        return to_dataset(records, case, cells)
