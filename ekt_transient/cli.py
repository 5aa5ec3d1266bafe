"""The ``ekt`` command line: a thin layer over the Python API.

Errors the user can fix (bad case, bad file, bad flag) print one line ``error: ...`` on
stderr and exit with status 2, before any output file is touched.  A solver that does not
converge exits with status 1 and says where and why.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from .case import CaseError, case_from_overrides, dump_toml, load_case
from .cli_args import (
    CASE_FLAGS,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    Parser,
    UsageError,
    add_case_arguments,
    case_from_args,
    checked_output,
    compile_notice,
    headless,
    interrupts,
    model_overrides,
    output_path,
    parse_angle,
    parse_number,
    parse_positive,
    report_failure,
    warn_small_angle,
)
from .io import ResultFileError, interrupt_handled


def cmd_check(args) -> int:
    if args.compile:   # warm the Numba cache ahead (e.g. right after installing)
        from . import warmup

        cold = warmup.is_cold()
        seconds = warmup.compile_kernels()
        print(f"{'compiled the kernels' if cold else 'the kernels were compiled already'};"
              f" {seconds:.1f} s; Numba cache: {warmup.cache_dir()}")
        if not args.case and all(getattr(args, f, None) is None
                             for f in ("M", "theta", "W", "ramp", "schedule")):
            return EXIT_OK   # no case to check
    case = case_from_args(args)
    sys.stdout.write(dump_toml(case))
    return EXIT_OK


def cmd_plot(args) -> int:
    from .io import check_output_folder, read_measured, read_result

    if not args.output.lower().endswith((".png", ".pdf", ".svg")):
        raise UsageError(f"plot output {args.output!r} must end in .png, .pdf or .svg")
    check_output_folder(args.output)
    counts = (("--style", args.style, args.results, "result file"),
              ("--label", args.label, args.results, "result file"),
              ("--data-label", args.data_label, args.data or [], "--data file"))
    for flag, values, files, what in counts:
        if values is not None and len(values) != len(files):
            n, m = len(values), len(files)
            raise UsageError(f"{flag} given {n} time{'s' * (n != 1)} for {m} {what}"
                             f"{'s' * (m != 1)}: give it once per {what}, in order,"
                             " or not at all")
    results = [read_result(path) for path in args.results]
    data = [read_measured(path, label)
            for path, label in zip(args.data or [], args.data_label or [None] * len(args.data or []))]
    for d in data:
        if d.ignored and not args.quiet:
            print(d.note(), file=sys.stderr)
    headless()
    from .plotting import profile_figure, save_figure

    save_figure(profile_figure(results, styles=args.style, labels=args.label, data=data,
                               title=args.title), args.output)
    print(f"wrote {args.output}")
    return EXIT_OK


def cmd_run(args) -> int:
    from .controller import (
        RunFailed,
        RunInterrupted,
        RunOptions,
        StartError,
        check_start,
        resume_history,
        run_history,
    )
    from .io import read_result, shielded, write_result
    from .progress import Progress
    from .pseudotime import ConvergenceError

    if getattr(args, "case", None):
        # a case file whose [geometry] is the cross-section (issue 31): its own command
        from .xsection.case import read_geometry

        geometry = read_geometry(args.case)
        if geometry is not None and geometry.kind == "cross_section":
            from .xsection.cli import run as cross_section_run

            return cross_section_run(args)
    path = output_path(args, allowed=(".npz",))
    final = checked_output(args.final, (".npz", ".csv", ".nc"), "--final") if args.final else None
    if args.netcdf:
        checked_output(args.netcdf, (".nc",), "--netcdf")
    every_ckpt = (parse_positive(args.checkpoint_every, "--checkpoint-every")
                  if args.checkpoint_every else None)
    if args.restart:
        flags = [(f"--{f}", getattr(args, f)) for f in CASE_FLAGS] + [
            ("--protocol", args.protocol), ("--start", args.start),
            ("--snapshots", args.snapshots), ("--ramp", args.ramp),
            ("--schedule", args.schedule), ("--log-snapshots", args.log_snapshots),
            ("--model", args.model)]
        given = [name for name, value in [("a case file", args.case)] + flags if value]
        if given:
            raise UsageError(f"--restart takes the case, the protocol and the snapshot cadence"
                             f" from the checkpoint, not {given[0]}; give -o, and --t-end to"
                             " extend the run to a later end (--every and --checkpoint-every"
                             " change its cadence)")
        t_end = parse_positive(args.t_end, "--t-end") if args.t_end else None
        every = parse_positive(args.every, "--every") if args.every else None
        if args.checkpoint:
            checked_output(args.checkpoint, (".npz",), "--checkpoint")
        # the checkpoints go beside the restart file (controller.restart_checkpoint) unless
        # --checkpoint names one; the checkpoint's cadence goes on unless told otherwise
        job: dict = dict(t_end=t_end)
        options = dict(checkpoint=args.checkpoint, every=every, checkpoint_every=every_ckpt)
        checkpoint = None
    else:
        checkpoint = args.checkpoint or (str(path.with_suffix("")) + ".ckpt.npz" if every_ckpt else None)
        if checkpoint:
            checked_output(checkpoint, (".npz",), "--checkpoint")
    if not args.restart:
        case = case_from_args(args)
        schedule = case.control.schedule
        if args.protocol == "dem" and schedule is not None:
            raise UsageError("--protocol dem sets its own slope schedule (a steep start lowered"
                             " to the case's angle); it cannot follow the case's schedule"
                             " (--ramp, --schedule or the case file): give one or the other")
        if args.t_end is None and schedule is None:
            raise UsageError("the following arguments are required: --t-end")
        t_end = parse_positive(args.t_end, "--t-end") if args.t_end else float(schedule[-1][0])
        snapshots = parse_positive(args.snapshots, "--snapshots", int) if args.snapshots else None
        if snapshots is not None and snapshots < 2:
            raise UsageError(f"--snapshots = {snapshots} is outside [2, inf)")
        every = parse_positive(args.every, "--every") if args.every else None
        steep = parse_angle(args.steep_deg, "--steep-deg") if args.protocol == "dem" else None
        start = read_result(args.start) if args.start else None
        if start is not None:
            try:
                check_start(case, start, f"--start {args.start}")
            except StartError as exc:
                raise UsageError(str(exc)) from None
        job = dict(case=case, t_end=t_end, snapshots=snapshots, start=start,
                   protocol=args.protocol)
        options = dict(every=every, checkpoint=checkpoint, checkpoint_every=every_ckpt,
                       log_snapshots=args.log_snapshots)
        if steep is not None:
            options["steep_deg"] = steep
    progress = Progress("run", quiet=args.quiet)

    started = []

    def on_start(run):
        started.append(run)
        compile_notice("run", quiet=args.quiet)
        progress.label = f"run {run.case.name} N={run.problem.N}"

    try:
        cadence = RunOptions(**options, progress=progress.physical, on_start=on_start)
        history = (resume_history(args.restart, **job, options=cadence) if args.restart
                   else run_history(**job, options=cadence))
    except RunInterrupted as exc:
        progress.close(interrupted=True)
        with shielded():     # a second Ctrl-C does not cut the history short
            exc.history.write(path)
        t = exc.history.t[-1]
        if exc.checkpoint:
            resume = (f"; the checkpoint {exc.checkpoint} (t = {exc.checkpoint_t:.6g}) continues"
                      f" it: ekt run --restart {exc.checkpoint} -o {path}")
        else:
            resume = "; no checkpoint (--checkpoint-every DT lets a run be continued)"
        raise KeyboardInterrupt(f"at t = {t:.6g}; wrote {path}: the history so far"
                                f" ({len(exc.history.t)} snapshots){resume}") from None
    except RunFailed as exc:
        progress.close()
        exc.history.write(path)
        status = report_failure(exc)
        print(f"wrote {path}: the history up to the failure, t = {exc.history.t[-1]:.6g}"
              f" ({len(exc.history.t)} snapshots; its 'failure' says why)", file=sys.stderr)
        return status
    except ConvergenceError as exc:
        progress.close()
        return report_failure(exc)
    progress.close()
    history.write(path)
    if args.netcdf:
        history.write(args.netcdf)
    last = history.final
    assert last is not None, "run_history sets the final state"
    if final is not None:
        write_result(final, last)
    st = last.stats
    run = started[0] if started else None
    saved = (f"; checkpoint {run.last_checkpoint[0]} (t = {run.last_checkpoint[1]:.6g})"
             if run is not None and run.checkpoints_written and run.last_checkpoint else "")
    print(f"wrote {path}: {len(history.t)} snapshots to t = {st['t']:.4g}, {st['steps']} steps "
          f"({st['rejected_steps']} rejected); final state: {last.summary()}, "
          f"steady residual {st['steady_residual']:.2e}; {st['wall_time']:.1f} s{saved}")
    return EXIT_OK


def cmd_animate(args) -> int:
    from .history import read_history
    from .io import check_output_folder

    out = output_path(args, allowed=(".gif", ".mp4"))
    check_output_folder(out)
    fps = int(parse_positive(args.fps, "--fps", int))
    history = read_history(args.history)
    headless()
    from .plotting import save_animation

    frames = save_animation(history, out, fps=fps, title=args.title)
    print(f"wrote {out}: {frames} frames")
    return EXIT_OK


def cmd_spacetime(args) -> int:
    from .history import read_history
    from .io import check_output_folder

    out = output_path(args, allowed=(".png", ".pdf", ".svg"))
    check_output_folder(out)
    history = read_history(args.history)
    headless()
    from .plotting import save_figure, spacetime_figure

    save_figure(spacetime_figure(history, title=args.title), out)
    print(f"wrote {out}")
    return EXIT_OK


def cmd_bvp(args) -> int:
    from .bvp import BVPError, solve_bvp_case, solve_bvp_stepped
    from .io import read_result, write_result
    from .progress import Progress
    from .pseudotime import ConvergenceError

    case = case_from_args(args)
    path = output_path(args)
    eps_i = parse_positive(args.eps_i, "--eps-i") if args.eps_i else None
    factor = parse_positive(args.eps_factor, "--eps-factor")
    if eps_i is None and factor <= 1.0:
        raise UsageError(f"--eps-factor = {args.eps_factor} is outside (1, inf)")
    guess = read_result(args.guess) if args.guess else None
    compile_notice(*(("bvp",) if guess is not None else ("bvp", "steady")), quiet=args.quiet)
    try:
        if guess is not None:
            result = solve_bvp_case(case, guess=guess, eps_i=eps_i, interface=args.interface,
                                    eps_factor=factor)
        else:  # the pseudo-time steady state, stepped in theta where that is not enough
            progress = Progress(f"bvp {case.name}: pseudo-time guess N=400", quiet=args.quiet)
            try:
                result = solve_bvp_stepped(case, eps_i=eps_i, interface=args.interface,
                                           eps_factor=factor, progress=progress.pseudo)
            finally:
                progress.close()
    except (BVPError, ConvergenceError) as exc:
        print(f"error: BVP not solved: {exc}", file=sys.stderr)
        return EXIT_FAILED
    write_result(path, result)
    print(f"wrote {path}: {result.summary()}, eps_i = {result.stats['eps_i']:.2e}, "
          f"{result.stats['nodes']} nodes, {result.stats['wall_time']:.2f} s")
    return EXIT_OK


BRANCH_RANGES = {"theta": ("theta_from", "theta_to"), "M": ("M_from", "M_to"),
                 "W": ("W_from", "W_to")}


def cmd_branch(args) -> int:
    from .branch import TraceOptions, trace
    from .pseudotime import ConvergenceError

    given = [name for name, (a, b) in BRANCH_RANGES.items()
             if getattr(args, a) is not None or getattr(args, b) is not None]
    if len(given) != 1:
        raise UsageError("ekt branch needs one range: --theta-from/--theta-to, --M-from/--M-to"
                         " or --W-from/--W-to")
    parameter = given[0]
    a, b = BRANCH_RANGES[parameter]
    if getattr(args, a) is None or getattr(args, b) is None:
        raise UsageError(f"ekt branch needs both --{a.replace('_', '-')} and"
                         f" --{b.replace('_', '-')}")
    lo_name = f"--{a.replace('_', '-')}"
    start = parse_number(getattr(args, a), float, lo_name)
    end = parse_number(getattr(args, b), float, f"--{b.replace('_', '-')}")
    # the start value stands in for the swept parameter of the case
    flag = {"theta": "theta", "M": "M", "W": "W"}[parameter]
    if getattr(args, flag) is None:
        setattr(args, flag, str(start))
    case = case_from_args(args)
    case.with_control(**{parameter: end})   # validates the end value
    if parameter == "theta":
        warn_small_angle(end, "--theta-to")
    path = checked_output(args.output, (".csv", ".nc"))
    figure = checked_output(args.figure, (".png", ".pdf", ".svg"), "--figure") if args.figure else None
    quiet = args.quiet

    def progress(rec):
        if not quiet:
            print(f"  theta = {rec['theta_deg']:.4f}  M = {rec['M']:g}  W = {rec['W']:g}  "
                  f"delta = {rec['delta']:.3f}  flux = {rec['flux']:.4f}  nu_h = {rec['nu_h']:.3f}"
                  f"  {'stable' if rec['stable'] == 1.0 else 'unstable' if rec['stable'] == 0.0 else ''}",
                  file=sys.stderr, flush=True)

    compile_notice("branch", quiet=quiet)
    try:
        result = trace(case, parameter, start, end, cells=args.cells and int(args.cells),
                       stability=not args.no_stability, options=TraceOptions(progress=progress))
    except (ConvergenceError, ValueError) as exc:
        print(f"error: branch not traced: {exc}", file=sys.stderr)
        return EXIT_FAILED
    result.write(path)
    if figure is not None:
        headless()
        from .plotting import branch_figure, save_figure

        save_figure(branch_figure(result), figure)
    print(f"wrote {path}: {result.summary()}; {result.wall_time:.1f} s")
    return EXIT_OK


def cmd_sweep(args) -> int:
    import tomllib

    from .case import load_case
    from .progress import Progress
    from .sweep import (
        SweepError,
        SweepOptions,
        parse_values,
        remove_parts,
        run_sweep,
        write_sweep,
    )

    table = {}
    if args.case:
        try:
            with open(args.case, "rb") as fh:
                table = tomllib.load(fh).pop("sweep", {})
        except (OSError, tomllib.TOMLDecodeError):
            table = {}   # load_case below reports the file's problem in one line
    lists = {}
    for name in ("M", "theta", "W"):
        given = getattr(args, name)
        if given is None and name in table:
            given = table[name]
            given = ",".join(map(str, given)) if isinstance(given, list) else str(given)
        if given is None:
            raise UsageError(f"ekt sweep needs --{name} LIST (a,b,c or start:stop:step) or"
                             f" {name} in the case file's [sweep] table")
        lists[name] = parse_values(given, f"--{name}")
    if args.case:
        unknown = set(table) - {"M", "theta", "W"}
        if unknown:
            raise UsageError(f"unknown key sweep.{sorted(unknown)[0]}; allowed: M, theta, W")
        case = load_case(args.case)
    else:
        # named from the grid's numbers, e.g. M15-25_theta22-30_W20-30
        name = "_".join(f"{k}{v[0]:g}" + (f"-{v[-1]:g}" if len(v) > 1 else "")
                        for k, v in lists.items())
        case = case_from_overrides({"case.mass_holdup": lists["M"][0],
                                    "case.inclination_deg": lists["theta"][0],
                                    "case.wall_spacing": lists["W"][0]}, name=name)
    if args.model:
        case = case.with_overrides(**model_overrides(args.model))
    warn_small_angle(lists["theta"][0], "--theta")
    for name in ("M", "theta", "W"):
        for value in (lists[name][0], lists[name][-1]):   # validate the grid's ends
            case.with_control(**{name: value})
    cells = parse_positive(args.cells, "--cells", int) if args.cells else case.numerics.cells
    if cells < 10:
        raise UsageError(f"--cells = {cells} is outside [10, inf)")
    workers = parse_positive(args.workers, "--workers", int)
    path = checked_output(args.output, (".nc", ".csv"))
    if path.suffix.lower() == ".nc":
        try:
            import xarray  # noqa: F401
        except ImportError:
            raise UsageError("-o .nc needs xarray (pip install -e \".[xarray]\"); or write"
                             " -o sweep.csv") from None
    total = len(lists["M"]) * len(lists["theta"]) * len(lists["W"])
    compile_notice("sweep", quiet=args.quiet)
    bar = Progress(f"sweep {total} cases", quiet=args.quiet)
    start = time.perf_counter()
    done = [0]

    def count(n, of):
        done[0] = n
        bar.count(n, of)

    try:
        records = run_sweep(case, lists["M"], lists["theta"], lists["W"], path, cells=cells,
                            options=SweepOptions(workers=workers, scheduler=args.scheduler,
                                                 progress=count, overwrite=args.overwrite))
        write_sweep(path, records, case, cells)
    except KeyboardInterrupt:
        interrupt_handled()
        bar.close(interrupted=True)
        raise KeyboardInterrupt(f"{done[0]} of {total} cases done, kept in {path}.parts/;"
                                " the same command goes on from them") from None
    except SweepError as exc:
        bar.close()
        raise UsageError(str(exc)) from None
    bar.close()
    if not args.keep_parts:
        remove_parts(path)     # the table holds everything now
    regimes: dict[str, int] = {}
    for r in records:
        regimes[r["regime"] or "failed"] = regimes.get(r["regime"] or "failed", 0) + 1
    counts = ", ".join(f"{v} {k}" for k, v in sorted(regimes.items()))
    print(f"wrote {path}: {len(records)} cases ({counts}) in {time.perf_counter() - start:.1f} s")
    return EXIT_OK


def cmd_plot_sweep(args) -> int:
    from pathlib import Path

    from .plotting import sweep_data, sweep_data_from_records
    from .sweep import SweepError, read_sweep_table

    out = checked_output(args.output, (".png", ".pdf", ".svg"))
    source = Path(args.sweep)
    suffix = source.suffix.lower()
    if suffix not in (".csv", ".nc"):
        raise UsageError(f"sweep file {source} must end in .csv or .nc (what ekt sweep -o"
                         " writes)")
    if not source.exists():
        raise UsageError(f"sweep file {source} does not exist")
    if suffix == ".csv":
        try:
            records, meta = read_sweep_table(source)
        except SweepError as exc:
            raise UsageError(str(exc)) from None
        # the sidecar gives the case and resolution; a table without one: the file's name
        table = sweep_data_from_records(records, meta or {"title": f"ekt_transient sweep {source.name}"})
    else:
        try:
            import xarray as xr
        except ImportError:
            raise UsageError(f"reading {source} needs xarray (pip install -e \".[xarray]\");"
                             " or plot the sweep's .csv table") from None
        try:
            ds = xr.load_dataset(source)
        except Exception as exc:
            raise UsageError(f"sweep file {source} cannot be read as NetCDF:"
                             f" {str(exc).splitlines()[0]}") from None
        if "regime" not in ds or "M" not in ds.dims:
            raise UsageError(f"{source} is not a sweep written by ekt sweep")
        table = sweep_data(ds)
    headless()
    from .plotting import save_figure, sweep_figure

    save_figure(sweep_figure(table, kind=args.kind), out)
    print(f"wrote {out}")
    return EXIT_OK


def cmd_steady(args) -> int:
    from .io import write_result
    from .progress import Progress
    from .pseudotime import ConvergenceError
    from .routes import solve_steady

    if getattr(args, "case", None):
        # a case file whose [geometry] is the cross-section (issue 31): its own command
        from .xsection.case import read_geometry

        geometry = read_geometry(args.case)
        if geometry is not None and geometry.kind == "cross_section":
            from .xsection.cli import steady as cross_section_steady

            return cross_section_steady(args)
    case = case_from_args(args)
    path = output_path(args)
    compile_notice("steady", quiet=args.quiet)
    progress = Progress(f"steady {case.name} N={case.numerics.cells}", quiet=args.quiet)
    try:
        result = solve_steady(case, progress=progress.pseudo)
    except ConvergenceError as exc:
        progress.close()
        return report_failure(exc)
    # an expanding column's answer came from physical time: its steps are time steps
    steps = "time steps" if result.regime == "expanding" else "pseudo-steps"
    progress.close(done=f"{result.stats['steps']} {steps}, max residual"
                        f" {result.stats['residual']:.2e}")
    write_result(path, result)
    print(f"wrote {path}: {result.summary()}; {result.stats['steps']} {steps}, "
          f"route {result.route}, residual {result.stats['residual']:.1e}, "
          f"{result.stats['wall_time']:.2f} s")
    return EXIT_OK


def fit_case(args, control: dict):
    """The case of ``ekt fit``: each data file names its run (M, theta, W), so a case file
    needs no [case] table and the flags are optional; the first file's run stands in."""
    import tomllib
    from pathlib import Path

    flags = any(getattr(args, f) is not None for f in ("M", "theta", "W"))
    # --cells and --model count with the data's run as with a case file
    extra = model_overrides(args.model)
    if args.cells is not None:
        extra["numerics.cells"] = parse_number(args.cells, int, "numerics.cells")
    if not args.case and not flags:
        return case_from_overrides({**control, **extra})
    if args.case and not flags:
        try:
            has_case = "case" in tomllib.loads(Path(args.case).read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            has_case = True      # load_case says what is wrong with the file
        if not has_case:
            return load_case(args.case, {**control, **extra})
    return case_from_args(args)


def cmd_fit(args) -> int:
    import json

    from .fit import FitError, fit
    from .io import atomic_write_bytes, read_measured

    if args.sample:
        return fit_sample(args)
    if not args.data:
        raise UsageError("ekt fit needs at least one --data FILE (or --sample to make one)")
    if not args.params:
        raise UsageError("ekt fit needs --params NAME[,NAME] (the numbers to fit)")
    params = [p.strip() for p in args.params.split(",") if p.strip()]
    fields_ = [f.strip() for f in args.fields.split(",") if f.strip()]
    out = checked_output(args.output or "fit.json", (".json",))
    figure = checked_output(args.figure, (".png", ".pdf", ".svg")) if args.figure else None
    data = [read_measured(path) for path in args.data]
    say = None if args.quiet else (lambda line: print(line, file=sys.stderr))
    if say is not None:
        for d in data:
            say(d.note())
    case = fit_case(args, data[0].control())
    compile_notice("steady", quiet=args.quiet)
    try:
        result = fit(case, data, params, fields_, max_evaluations=args.max_evaluations,
                     progress=say)
    except FitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    atomic_write_bytes(out, (json.dumps(result.to_dict(), indent=2) + "\n").encode())
    if figure is not None:
        headless()
        from .plotting import fit_figure, save_figure

        save_figure(fit_figure(result), figure)
    print(result.summary())
    print(f"wrote {out}" + (f" and {figure}" if figure else ""))
    return EXIT_OK


def fit_sample(args) -> int:
    """``ekt fit CASE --sample -o data.csv``: the case's steady state sampled at
    ``--points`` heights with relative noise ``--noise`` (seeded), written as measured
    data with its M, theta, W: a first data file to try the fit on."""
    import numpy as np

    from .fit import sample
    from .io import write_measured
    from .pseudotime import ConvergenceError
    from .routes import solve_steady

    if args.data or args.params:
        raise UsageError("--sample makes a data file from the case: give it -o data.csv, not"
                         " --data or --params (fit it afterwards with --data data.csv)")
    out = checked_output(args.output or "sample.csv", (".csv",))
    points = int(parse_positive(args.points, "--points", int))
    if points < 2:
        raise UsageError(f"--points = {points} is outside [2, inf)")
    noise = parse_number(args.noise, float, "--noise")
    if not 0.0 <= noise < 1.0:
        raise UsageError(f"--noise = {args.noise} is outside [0, 1) (relative)")
    fields_ = [f.strip() for f in args.fields.split(",") if f.strip()]
    unknown = [f for f in fields_ if f not in ("nu", "u", "T", "p", "s")]
    if unknown or not fields_:
        raise UsageError(f"--fields {args.fields!r}: give some of nu, u, T, p, s")
    case = case_from_args(args)
    compile_notice("steady", quiet=args.quiet)
    try:
        result = solve_steady(case)
    except ConvergenceError as exc:
        return report_failure(exc)
    if result.regime == "rest":
        raise UsageError(f"{case.name} is at rest ({result.summary()}): no profiles to sample")
    # inside the flow: away from the base and from the top half cell
    z = np.linspace(0.0, result.h, points + 2)[1:-1]
    data = sample(result, z, fields_, noise=noise, rng=np.random.default_rng(args.seed),
                  label=f"sample of {case.name}")
    write_measured(out, data)
    print(f"wrote {out}: {points} heights of {', '.join(fields_)} from the steady state of"
          f" {case.name} (M = {result.M:g}, theta = {result.theta_deg:g}, W = {result.W:g}),"
          f" relative noise {noise:g}, seed {args.seed}; fit it: ekt fit --data {out}"
          " --params NAME")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    from ._version import __version__

    parser = Parser(prog="ekt", description="Extended kinetic theory of granular flow over"
                     " and within an erodible bed: a column solver in pseudo-time and in"
                     " physical time (docs/model.md).")
    parser.add_argument("--version", action="version", version=f"ekt_transient {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    check = sub.add_parser("check", help="validate a case and print it fully resolved;"
                           " --compile: compile the kernels ahead")
    add_case_arguments(check)
    check.add_argument("--compile", action="store_true", help="compile the numerical kernels"
                       " now (once per machine, ~20-30 s) and print where Numba caches them")
    check.add_argument("--quiet", action="store_true", help="no notes on stderr (every command"
                      " takes --quiet; this one shows no progress)")
    check.set_defaults(func=cmd_check)
    plot = sub.add_parser("plot", help="draw steady profiles (paper figs 2-5 layout): p, s, T,"
                          " u, nu and nu in the bed against z")
    plot.add_argument("results", nargs="+", help="result files (.npz, .csv or .nc)")
    plot.add_argument("-o", "--output", required=True, help="figure file (.png/.pdf/.svg)")
    plot.add_argument("--style", action="append", choices=("line", "markers"),
                      help="line or markers, once per result file in order (default: markers"
                      " for a BVP result, lines otherwise)")
    plot.add_argument("--label", action="append", metavar="TEXT", help="legend entry, once per"
                      " result file in order (default: M, theta, W and the solver)")
    plot.add_argument("--data", action="append", metavar="FILE.csv", help="measured profile"
                      " (DEM, experiment) to overlay as symbols: a CSV whose header names z and"
                      " any of nu,u,T,p,s; '#' comments, '# label = TEXT' names it; repeatable")
    plot.add_argument("--data-label", action="append", metavar="TEXT", help="legend entry,"
                      " once per --data file (default: its '# label =' line or file name)")
    plot.add_argument("--title", metavar="TEXT", help="figure title (default: the case(s))")
    plot.add_argument("--quiet", action="store_true", help="no notes on stderr (every command"
                      " takes --quiet; this one shows no progress)")
    plot.set_defaults(func=cmd_plot)
    run = sub.add_parser("run", help="physical-time run of the full unsteady balances")
    add_case_arguments(run)
    run.add_argument("--t-end", metavar="T", help="end time (units (d/g)^1/2; default the end"
                     " of --ramp/--schedule)")
    slope = run.add_mutually_exclusive_group()
    slope.add_argument("--ramp", metavar="FROM:TO:RATE", help="tilt the slope from FROM to TO"
                       " degrees at RATE degrees per time unit, then hold it (a slope schedule;"
                       " e.g. --ramp 30:18:0.01); replaces --theta")
    slope.add_argument("--schedule", metavar="T0:TH0,T1:TH1,...", help="slope schedule:"
                       " theta(t) piecewise linear through these points, constant after"
                       " (e.g. --schedule 0:30,100:30,1300:18); replaces --theta")
    cadence = run.add_mutually_exclusive_group()
    cadence.add_argument("--snapshots", metavar="K", help="number of snapshots (default 50,"
                         " 200 with --protocol dem; every corner of a slope schedule is one"
                         " too)")
    cadence.add_argument("--every", metavar="DT", help="snapshot interval")
    run.add_argument("--log-snapshots", action="store_true", help="space the snapshots evenly"
                     " in ln t (from t_end/10^4), where a run that settles changes fastest")
    run.add_argument("--protocol", choices=("dem",), help="dem: the DEM preparation, a steep"
                     " slope (--steep-deg, 70) for 10 time units, lowered to the case's over 10")
    run.add_argument("--steep-deg", default="70", metavar="DEG", help="steep angle of --protocol dem")
    run.add_argument("--start", metavar="FILE", help="start from a steady result (.npz/.csv/.nc)"
                     " of the same M and material instead of the loose packing (another"
                     " theta, W or N is carried over)")
    run.add_argument("--final", metavar="FILE", help="also write the final state as a"
                     " result (.npz/.csv/.nc)")
    run.add_argument("--netcdf", metavar="FILE", help="also write the history as NetCDF (.nc)")
    run.add_argument("--checkpoint-every", metavar="DT", help="write a checkpoint every DT")
    run.add_argument("--checkpoint", metavar="FILE", help="checkpoint file (default"
                     " OUTPUT.ckpt.npz; with --restart, beside the checkpoint restarted, named"
                     " by the run's end: CKPT.tEND.npz); alone, only the end is checkpointed")
    run.add_argument("--restart", metavar="CKPT", help="continue a checkpointed run (the case,"
                     " the protocol, the snapshot spacing and the checkpoint interval come"
                     " from the checkpoint; --every and --checkpoint-every change them); with"
                     " --t-end later than its end, extend it (a run that checkpoints writes"
                     " one at its end); CKPT itself is never written over")
    run.add_argument("-o", "--output", default="history.npz", help="history (.npz;"
                     " default history.npz)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)
    anim = sub.add_parser("animate", help="animate a history: nu, u, T against z, interface")
    anim.add_argument("history", help="history written by ekt run: .npz (ekt run -o) or"
                      " NetCDF .nc (ekt run --netcdf)")
    anim.add_argument("-o", "--output", required=True, help="bed.gif or bed.mp4")
    anim.add_argument("--fps", default="12", metavar="FPS", help="frames per second (default 12)")
    anim.add_argument("--title", metavar="TEXT", help="replaces the case name in each frame's"
                      " title (M, theta, W, t and delta are always shown)")
    anim.add_argument("--quiet", action="store_true", help="no notes on stderr (every command"
                      " takes --quiet; this one shows no progress)")
    anim.set_defaults(func=cmd_animate)
    st = sub.add_parser("spacetime", help="nu(z, t) (flow and bed in two colour scales) with"
                        " delta(t), h(t), flux(t), theta(t)")
    st.add_argument("history", help="history written by ekt run: .npz (ekt run -o) or"
                    " NetCDF .nc (ekt run --netcdf)")
    st.add_argument("-o", "--output", required=True, help="figure (.png/.pdf/.svg)")
    st.add_argument("--title", metavar="TEXT", help="figure title (default: the case)")
    st.add_argument("--quiet", action="store_true", help="no notes on stderr (every command"
                      " takes --quiet; this one shows no progress)")
    st.set_defaults(func=cmd_spacetime)
    bvp = sub.add_parser("bvp", help="the paper's two-region steady BVP (solve_bvp), seeded by"
                         " the pseudo-time steady state")
    add_case_arguments(bvp)
    bvp.add_argument("--guess", metavar="FILE", help="initial guess: any steady result"
                     " (default: ekt steady at N = 400)")
    bvp.add_argument("--eps-i", metavar="GAP", help="nu_c - nu where the collisional region"
                     " starts (default: --eps-factor times the singular gap)")
    bvp.add_argument("--eps-factor", metavar="K", default="2", help="multiple of the"
                     " near-singular gap at the interface temperature (default 2)")
    bvp.add_argument("--interface", choices=("pressure", "volume_fraction"), default="pressure",
                     help="continuity of p (consistent, default) or of nu (the paper's literal form)")
    bvp.add_argument("-o", "--output", default="bvp.npz", help="result (.npz, .csv or .nc;"
                     " default bvp.npz)")
    bvp.add_argument("--quiet", action="store_true", help="no progress bar (of the pseudo-time"
                     " guess)")
    bvp.set_defaults(func=cmd_bvp)
    steady = sub.add_parser("steady", help="steady state by pseudo-time relaxation from the"
                            " loose packing")
    add_case_arguments(steady)
    steady.add_argument("-o", "--output", default="steady.npz", help="result (.npz, .csv or"
                        " .nc; default steady.npz)")
    steady.add_argument("--quiet", action="store_true", help="no progress bar")
    steady.set_defaults(func=cmd_steady)
    branch = sub.add_parser("branch", help="pseudo-arclength continuation of the steady branch"
                            " in theta, M or W: folds, stability, bed appearance")
    add_case_arguments(branch)
    for name, (a, b) in BRANCH_RANGES.items():
        unit = "degrees" if name == "theta" else "value"
        metavar = "DEG" if name == "theta" else name
        branch.add_argument(f"--{a.replace('_', '-')}", metavar=metavar,
                            help=f"start of the {name} range ({unit}); solved by ekt steady")
        branch.add_argument(f"--{b.replace('_', '-')}", metavar=metavar,
                            help=f"end of the {name} range ({unit})")
    branch.add_argument("--no-stability", action="store_true", help="skip the eigenvalues of"
                        " the physical-time Jacobian (faster)")
    branch.add_argument("--figure", metavar="FILE", help="also draw the bifurcation diagram"
                        " (.png/.pdf/.svg)")
    branch.add_argument("-o", "--output", default="branch.csv", help="points (.csv or .nc;"
                        " default branch.csv)")
    branch.add_argument("--quiet", action="store_true", help="no line per point")
    branch.set_defaults(func=cmd_branch)
    sw = sub.add_parser("sweep", help="steady states over a grid of M, theta, W (stepping"
                        " along each theta line, process pool or Dask), resumable")
    sw.add_argument("case", nargs="?", help="case file (TOML; material, numerics, optional"
                    " [sweep] table with M, theta, W)")
    for flag, text in (("M", "mass hold-ups"), ("theta", "inclinations in degrees"),
                       ("W", "sidewall spacings")):
        sw.add_argument(f"--{flag}", metavar="LIST", help=f"{text}: a,b,c or start:stop:step"
                        " (stop included)")
    sw.add_argument("--cells", metavar="N", help="number of mass cells (default the case's)")
    sw.add_argument("--model", action="append", metavar="KEY=VALUE",
                    help="set a [model] option or parameter of every case, e.g. --model"
                         " top=mean_free_path (repeatable; docs/model_options.md)")
    sw.add_argument("--workers", default="1", metavar="N", help="lines in parallel on a local"
                    " process pool (default 1)")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="a Dask distributed scheduler"
                    " (tcp://host:8786) instead of the pool (extra: cluster)")
    sw.add_argument("-o", "--output", default="sweep.nc", help="table: .nc (xarray Dataset)"
                    " or .csv (one row per case); finished lines are kept in OUTPUT.parts/"
                    " until the table is written (a killed sweep restarts from them)")
    sw.add_argument("--keep-parts", action="store_true", help="keep OUTPUT.parts/ after the"
                    " table is written")
    sw.add_argument("--overwrite", action="store_true", help="discard the parts of another"
                    " sweep left in OUTPUT.parts/ (the output file itself is always replaced)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)
    ft = sub.add_parser("fit", help="fit material or model parameters to measured profiles"
                        " (weighted least squares over every data file together)")
    add_case_arguments(ft)
    ft.add_argument("--data", action="append", metavar="FILE", help="measured profiles (.csv:"
                    " z and any of u, nu, T, p, s, optional u_sd ...; '# M = ..', '# theta = ..',"
                    " '# W = ..' header lines or its sidecar give the run; other columns are"
                    " ignored), or a result of ekt steady (.npz/.csv/.nc); repeat for several"
                    " runs")
    ft.add_argument("--params", metavar="NAME[,NAME]", help="[material] or [model]"
                    " numbers to fit, e.g. wall_friction_constant,effective_restitution")
    ft.add_argument("--fields", default="u,nu,T", metavar="F[,F]", help="fields compared"
                    " (default u,nu,T; T in ln T); with --sample, the fields sampled")
    ft.add_argument("--sample", action="store_true", help="instead of fitting, write synthetic"
                    " data: the case's steady state at --points heights with relative noise"
                    " --noise (seed --seed) to -o data.csv, with its M, theta, W")
    ft.add_argument("--points", default="20", metavar="K", help="heights of --sample (default 20)")
    ft.add_argument("--noise", default="0.02", metavar="X", help="relative noise of --sample"
                    " (default 0.02; also its standard deviations)")
    ft.add_argument("--seed", type=int, default=1, metavar="S", help="random seed of --sample"
                    " (default 1)")
    ft.add_argument("-o", "--output", help="the fit (.json; default fit.json); with --sample"
                    " the data (.csv; default sample.csv)")
    ft.add_argument("--figure", metavar="FILE", help="data and fitted profiles (.png/.pdf/.svg)")
    ft.add_argument("--max-evaluations", type=int, default=60, metavar="K",
                    help="residual evaluations allowed (default 60)")
    ft.add_argument("--quiet", action="store_true", help="no line per evaluation")
    ft.set_defaults(func=cmd_fit)
    ps = sub.add_parser("plot-sweep", help="regime maps, flux(theta) and the sidewall scaling"
                        " of a sweep")
    ps.add_argument("sweep", help="sweep written by ekt sweep: .csv table or .nc Dataset"
                    " (.nc needs xarray)")
    ps.add_argument("-o", "--output", required=True, help="figure (.png/.pdf/.svg)")
    ps.add_argument("--kind", default="all", choices=("all", "map", "flux", "scaling"),
                    help="which panels (default all)")
    ps.add_argument("--quiet", action="store_true", help="no notes on stderr (every command"
                      " takes --quiet; this one shows no progress)")
    ps.set_defaults(func=cmd_plot_sweep)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    with interrupts() as received:
        try:
            args = parser.parse_args(argv)
            if args.command is None:
                parser.print_help()
                return EXIT_USAGE
            return args.func(args)
        except (UsageError, CaseError, ResultFileError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt as exc:
            interrupt_handled()
            # the one line of an interrupted command; a command that keeps something (a
            # run's history, a sweep's parts) wrote it on the way out and says so here
            detail = f": {exc}" if str(exc) else ""
            print(f"error: interrupted ({received()}){detail}", file=sys.stderr)
            if argv is None:
                # the command line: exit now.  An interrupt that passed through eval'd
                # code (an import, e.g. numpy.f2py's) marks it unhandled for CPython, which
                # then ends the process by SIGINT (status -2) at exit, after this line.
                # os._exit skips multiprocessing's exit handler: end any worker here
                import multiprocessing

                for child in multiprocessing.active_children():
                    child.terminate()
                    child.join(timeout=5)
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(EXIT_INTERRUPTED)
            return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
