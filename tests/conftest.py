import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "runs"
sys.path.insert(0, str(Path(__file__).resolve().parent))   # tests/limits.py


def repo_env(env=None):
    """``env`` (default os.environ) with this checkout first on PYTHONPATH: a subprocess
    started in a temporary folder imports the package under test, not another installed
    copy."""
    env = dict(os.environ if env is None else env)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env


def run_ekt(*args, cwd=None, env=None):
    """Run the CLI as a user would (python -m keeps it independent of PATH)."""
    return subprocess.run([sys.executable, "-m", "ekt_transient", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, env=repo_env(env))


def run_script(path, *args, cwd=None):
    """Run a script of examples/, benchmarks/ or studies/ as a user would, with this checkout's
    package."""
    return subprocess.run([sys.executable, str(path), *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=repo_env())


@pytest.fixture
def ekt():
    return run_ekt


@pytest.fixture(scope="session")
def steady_solution():
    """Steady states shared by the whole session: ``steady_solution(M, theta, W, N,
    deposition=True)`` solves each case once."""
    from ekt_transient import paper_case, solve_steady

    cache = {}

    def get(M, theta, W, N, deposition=True):
        key = (M, theta, W, N, deposition)
        if key not in cache:
            cache[key] = solve_steady(paper_case(M, theta, W), cells=N, deposition=deposition)
        return cache[key]

    return get


@pytest.fixture(scope="session")
def bvp_solution(steady_solution):
    """BVP solutions shared by the session, seeded by the pseudo-time steady state at N = 400:
    ``bvp_solution((M, theta, W), **options)``."""
    from ekt_transient import paper_case
    from ekt_transient.bvp import solve_bvp_case

    cache = {}

    def get(case3, **kw):
        key = (case3, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = solve_bvp_case(paper_case(*case3), guess=steady_solution(*case3, 400),
                                        **kw)
        return cache[key]

    return get


GOOD = "[case]\nmass_holdup = 25.0\ninclination_deg = 30.0\nwall_spacing = 30.0\n"


def refused(proc, *fragments):
    """Exit 2, one line naming the problem, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
