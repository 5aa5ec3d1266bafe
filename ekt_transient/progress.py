"""Progress display for long runs: a tqdm bar on stderr with time, step and residual."""
from __future__ import annotations

import sys


class Progress:
    """Callable handed to the steppers; ``quiet`` (or a non-tty without force) shows nothing."""

    def __init__(self, label: str, quiet: bool = False, unit: str = "step"):
        self.bar = None
        if not quiet:
            from tqdm import tqdm

            self.bar = tqdm(desc=label, unit=unit, file=sys.stderr, dynamic_ncols=True,
                            mininterval=0.2, leave=True)

    def pseudo(self, step, tau, dtau, residual, norm):
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(f"tau={tau:.3g} dtau={dtau:.2g} residual={residual:.2e}",
                                     refresh=False)

    def physical(self, step, t, dt, t_end, residual):
        if self.bar is not None:
            if self.bar.total is None:
                self.bar.total = t_end
                self.bar.unit = "time"
            self.bar.n = min(t, t_end)
            self.bar.set_postfix_str(f"t={t:.4g} dt={dt:.2g} residual={residual:.2e}",
                                     refresh=False)
            self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()
