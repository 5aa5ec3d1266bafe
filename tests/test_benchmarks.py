"""Every script of benchmarks/ runs at its smallest size (``--smoke``) and exits 0, so that
a benchmark cannot silently break.  Nothing here is timed: the timings the scripts print
are for reading, not for pass/fail (docs/benchmarks.md)."""
import re

import pytest
from conftest import ROOT, run_script

BENCHMARKS = ROOT / "benchmarks"
SMOKE = {
    "bench_steady": [("--smoke",), ("--smoke", "--jacobian", "fd")],
    "bench_physical": [("--smoke",)],
    "bench_sweep": [("--smoke",)],
    "bench_xsection": [("--smoke",)],
}


def test_every_benchmark_has_a_smoke_run():
    assert {p.stem for p in BENCHMARKS.glob("*.py")} == set(SMOKE)


@pytest.mark.slow
@pytest.mark.parametrize("name, args", [(n, a) for n, runs in SMOKE.items() for a in runs],
                         ids=lambda v: v if isinstance(v, str) else " ".join(v))
def test_benchmark_smoke_run(name, args, tmp_path):
    done = run_script(BENCHMARKS / f"{name}.py", *args, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    out = done.stdout
    if name == "bench_steady":
        jac = "fd" if "fd" in args else "exact"
        assert f"solves with the {jac} Jacobian" in out
        assert re.search(r"^\s+50\s", out, re.M), out      # the row of N = 50
    elif name == "bench_physical":
        rows = re.findall(r"^\s+\(\d+, \d+, \d+\)\s", out, re.M)
        assert len(rows) == 5, out
    elif name == "bench_sweep":
        assert "theta line of 3 angles" in out and "one `ekt sweep` process" in out, out
    elif name == "bench_xsection":
        rows = re.findall(r"^\s+[23]\s+\d+\s", out, re.M)
        assert len(rows) == 2 and "COLAMD" in out, out
    assert not list(tmp_path.iterdir()), "a smoke run writes nothing into its folder"
