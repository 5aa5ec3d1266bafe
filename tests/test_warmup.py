"""The first run says that it compiles: one line on stderr when the Numba cache is cold,
none with --quiet or once the cache is warm; `ekt check --compile` warms it and says where
it is.  Each run gets its own empty NUMBA_CACHE_DIR."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CASE = str(ROOT / "runs" / "paper_M25_theta30_W30.toml")
NOTICE = "compiling the numerical kernels"


def run(args, cache, cwd):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env,
                          cwd=cwd, timeout=600)


@pytest.mark.parametrize("quiet", [False, True])
def test_the_notice_names_the_cache_when_cold_and_not_when_quiet(tmp_path, quiet):
    code = ("from ekt_transient import warmup; "
            f"print(warmup.notice_if_cold('steady', 'run', quiet={quiet}))")
    done = run(["-c", code], tmp_path / "cache", tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(not quiet)
    if quiet:
        assert NOTICE not in done.stderr
    else:
        line = [ln for ln in done.stderr.splitlines() if NOTICE in ln]
        assert len(line) == 1 and str(tmp_path / "cache") in line[0], done.stderr


def test_every_listed_entry_point_is_a_cached_numba_kernel():
    from ekt_transient import warmup

    for dispatcher in warmup.entry_points():
        assert dispatcher._cache._cache_path, dispatcher   # cache=True


@pytest.mark.slow
def test_a_cold_cache_is_announced_once(tmp_path):
    cache = tmp_path / "cache"
    steady = ["-m", "ekt_transient", "steady", CASE, "--cells", "50", "-o", "s.npz"]
    quiet = run(steady + ["--quiet"], cache, tmp_path)            # compiles, silently
    assert quiet.returncode == 0, quiet.stderr
    assert NOTICE not in quiet.stderr
    warm = run(steady, cache, tmp_path)                             # nothing to compile
    assert warm.returncode == 0 and NOTICE not in warm.stderr, warm.stderr
    # the first command compiled every command's kernels: ekt run and ekt bvp compile
    # nothing more and say nothing (the notice's "once")
    for args in (["run", CASE, "--t-end", "1", "--cells", "20", "-o", "h.npz"],
                 ["bvp", CASE, "--guess", "s.npz", "-o", "b.npz"]):
        done = run(["-m", "ekt_transient", *args], cache, tmp_path)
        assert done.returncode == 0, done.stderr
        assert NOTICE not in done.stderr, done.stderr
    check = ("from ekt_transient import warmup; "
             "print([job for job in warmup.JOBS if warmup.is_cold(job)])")
    assert run(["-c", check], cache, tmp_path).stdout.strip() == "[]"


@pytest.mark.slow
def test_a_cold_cache_is_announced_once_whichever_command_is_first(tmp_path):
    cache = tmp_path / "cache"
    history = run(["-m", "ekt_transient", "run", CASE, "--t-end", "1", "--cells", "20",
                   "-o", "h.npz"], cache, tmp_path)
    assert history.returncode == 0, history.stderr
    assert sum(NOTICE in ln for ln in history.stderr.splitlines()) == 1, history.stderr
    assert "wrote h.npz" in history.stdout and NOTICE not in history.stdout
    steady = run(["-m", "ekt_transient", "steady", CASE, "--cells", "50", "-o", "s.npz"],
                 cache, tmp_path)
    assert steady.returncode == 0 and NOTICE not in steady.stderr, steady.stderr


@pytest.mark.slow
def test_check_compile_warms_every_job(tmp_path):
    cache = tmp_path / "cache"
    done = run(["-m", "ekt_transient", "check", "--compile"], cache, tmp_path)
    assert done.returncode == 0, done.stderr
    assert "compiled the kernels" in done.stdout and str(cache) in done.stdout
    check = ("from ekt_transient import warmup; "
             "print([job for job in warmup.JOBS if warmup.is_cold(job)])")
    cold = run(["-c", check], cache, tmp_path)
    assert cold.stdout.strip() == "[]", cold.stdout + cold.stderr
