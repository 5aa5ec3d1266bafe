"""Progress of long runs, suited to where stderr goes: a tqdm bar on a terminal; on a file
or a pipe, at most one line every ``interval`` seconds and a final line.

Quantities have one name each: pseudo-time steps report ``max residual`` (the largest
scaled steady residual, the convergence measure of ``ekt steady``); physical-time steps
report ``rate`` (the RMS of dy/dt weighted by the error tolerances), which is not the
``steady residual`` of the run's summary line.
"""
from __future__ import annotations

import sys
import time


def _clock(seconds: float) -> str:
    minutes, sec = divmod(int(seconds), 60)
    return f"{minutes}:{sec:02d}"


class Progress:
    """Callable sink handed to the steppers (:meth:`pseudo`, :meth:`physical`).

    Parameters
    ----------
    label : str
        Shown before every update (e.g. the case and N).
    quiet : bool
        Show nothing.
    stream : file, optional
        Where to write (default ``sys.stderr``).
    interval : float
        Seconds between lines when ``stream`` is not a terminal.
    """

    def __init__(self, label: str, quiet: bool = False, stream=None, interval: float = 10.0):
        self.label = label
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.interval = interval
        self.start = time.monotonic()
        self.last_line = self.start
        self.last_text = ""
        self.bar = None
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.steps = 0      # over every call (grid levels restart the steppers' count)

    def _bar(self, total=None):
        if self.bar is None:
            from tqdm import tqdm

            fmt = ("{desc}: {percentage:3.0f}%|{bar}| {postfix} [{elapsed}<{remaining}]"
                   if total is not None else "{desc}: {n_fmt} steps [{elapsed}] {postfix}")
            self.bar = tqdm(desc=self.label, total=total, file=self.stream, dynamic_ncols=True,
                            mininterval=0.2, leave=True, bar_format=fmt)
        return self.bar

    def _line(self, text: str, force: bool = False):
        self.last_text = text
        now = time.monotonic()
        if force or now - self.last_line >= self.interval:
            self.last_line = now
            print(f"{self.label}: {text} ({_clock(now - self.start)})", file=self.stream,
                  flush=True)

    def pseudo(self, step, tau, dtau, residual, norm):
        """One pseudo-time step of ``pseudotime.pseudo_time``."""
        if self.quiet:
            return
        self.steps += 1
        text = f"step {self.steps}, tau {tau:.3g}, dtau {dtau:.2g}, max residual {residual:.2e}"
        if self.tty:
            bar = self._bar()
            bar.update(1)
            bar.set_postfix_str(text.split(", ", 1)[1], refresh=False)
        else:
            self._line(text)

    def count(self, done, total):
        """Cases done of a sweep."""
        if self.quiet:
            return
        text = f"{done} of {total} cases"
        if self.tty:
            bar = self._bar(total=float(total))
            bar.n = done
            bar.set_postfix_str(text, refresh=False)
            bar.refresh()
        else:
            self._line(text, force=done in (0, total) and not self.last_text)

    def physical(self, step, t, dt, t_end, rate):
        """One accepted step of ``bdf2.bdf2``."""
        if self.quiet:
            return
        text = f"t = {t:.4g} of {t_end:.4g}, step {step}, dt {dt:.2g}, rate {rate:.2e}"
        if self.tty:
            bar = self._bar(total=1.0)
            bar.n = min(t / t_end, 1.0)
            bar.set_postfix_str(text, refresh=False)
            bar.refresh()
        else:
            self._line(text)

    def close(self, interrupted: bool = False, done: str | None = None):
        """End the bar, or print the last line: ``done: `` and ``done`` (the command's
        own count, which also counts the steps of relaxations that report no progress,
        such as the deposition trials) or else the last update; no line when
        ``interrupted`` (the command's one line says where it stopped)."""
        if self.quiet:
            return
        if self.bar is not None:
            self.bar.close()
        elif self.last_text and not interrupted:
            self._line(f"done: {done or self.last_text}", force=True)
