"""Interrupts end every command with one line and exit 130, leaving no process behind and
keeping what the command can resume from (docs/cli.md, "Interrupts")."""
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, repo_env

# The seeds of the interrupt times: each run interrupts the sweep at its own point (pool
# starting, workers compiling or solving, a part being written) and repeats it.
SEEDS = range(3)


def _group_members(pgid: int) -> list[int]:
    """Live processes of process group ``pgid`` (zombies are dead), read off /proc."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # "pid (comm) state ppid pgrp ...": comm may hold spaces, split after its ')'
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            found.append(int(entry.name))
    return found


def _children(pid: int) -> list[int]:
    try:
        import psutil
    except ImportError:
        return []
    try:
        return [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


_STARTED: list = []


@pytest.fixture(autouse=True)
def _no_process_left():
    """Whatever a test asserts, the processes it started do not outlive it (a failed test
    killed its command's group)."""
    yield
    while _STARTED:
        proc = _STARTED.pop()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _start(args, cwd):
    """``ekt ARGS`` in a session of its own (its pid is its process group), stderr read
    line by line by a thread: (process, lines)."""
    proc = subprocess.Popen([sys.executable, "-m", "ekt_transient", *args], cwd=cwd,
                            env=repo_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    proc.reader = reader
    _STARTED.append(proc)
    return proc, lines


def _wait_for(lines, text, proc, timeout=120.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        if any(text in line for line in lines):
            return
        time.sleep(0.02)
    raise AssertionError(f"{text!r} never appeared on stderr: {lines}")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes off /proc")
@pytest.mark.parametrize("seed", SEEDS)
def test_ctrl_c_ends_a_pool_sweep_and_its_workers(tmp_path, seed):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) at a seeded
    moment of a 2-worker sweep: exit 130 within seconds, one line, no traceback from any
    process, no worker left, and the same command resumes from the parts."""
    args = ["sweep", "--M", "25", "--theta", "20:40:1", "--W", "10,30", "--workers", "2",
            "-o", "swj.csv"]
    proc, lines = _start(args, tmp_path)
    # the sweep's first progress line is printed before the pool starts
    _wait_for(lines, "0 of 42 cases", proc)
    time.sleep(random.Random(seed).uniform(0.0, 3.0))
    workers = _children(proc.pid)
    os.killpg(proc.pid, signal.SIGINT)
    try:
        code = proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise AssertionError("the interrupted sweep did not end within 15 s") from None
    proc.reader.join(timeout=5)
    err = "".join(lines)
    assert code == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    last = [line for line in lines if line.startswith("error:")]
    assert len(last) == 1 and last[0].startswith("error: interrupted (SIGINT)"), err
    assert "the same command goes on from them" in last[0]
    end = time.monotonic() + 5.0       # the workers are reaped by the pool's terminate
    while (_group_members(proc.pid) or any(map(_alive, workers))) and time.monotonic() < end:
        time.sleep(0.05)
    assert _group_members(proc.pid) == [], "a process of the sweep survived it"
    assert not any(map(_alive, workers)), "a worker survived the sweep"
    assert (tmp_path / "swj.csv.parts" / "manifest.json").exists()
    assert not list((tmp_path / "swj.csv.parts").glob(".*tmp*")), "a half-written part"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_run_keeps_its_history_and_names_its_checkpoint(tmp_path, sig):
    """An interrupted ``ekt run`` writes its history so far, as a failed run does, and
    names the checkpoint and the ``--restart`` command that continues it."""
    args = ["run", str(ROOT / "runs" / "paper_M25_theta30_W30.toml"), "--t-end", "1e5",
            "--cells", "40", "--checkpoint-every", "1", "-o", "int.npz"]   # long: a checkpoint each unit
    proc, lines = _start(args, tmp_path)
    end = time.monotonic() + 120
    while not (tmp_path / "int.ckpt.npz").exists() and time.monotonic() < end:
        time.sleep(0.02)
    proc.send_signal(sig)
    code = proc.wait(timeout=15)
    proc.reader.join(timeout=5)
    err = "".join(lines)
    assert code == 130, err
    assert "Traceback" not in err, err
    (line,) = [ln for ln in lines if ln.startswith("error:")]
    assert line.startswith(f"error: interrupted ({sig.name}): at t = ")
    assert "wrote int.npz: the history so far" in line
    assert "ekt run --restart int.ckpt.npz -o int.npz" in line
    history = np.load(tmp_path / "int.npz")
    assert str(history["failure"]).startswith("interrupted at t = ")
    assert 0.0 < float(history["t"][-1]) < 1e5


@pytest.mark.parametrize("seed", SEEDS)
def test_an_interrupt_at_any_moment_of_a_run_is_one_line(tmp_path, seed):
    """SIGINT at a seeded moment of ``ekt run`` from its start: while it imports, loads the
    cached kernels (Numba's unpickling of a kernel's constants on its first call turned an
    interrupt there into a SystemError and a traceback) or steps."""
    args = ["run", str(ROOT / "runs" / "paper_M25_theta30_W30.toml"), "--t-end", "1e5",
            "--checkpoint-every", "1", "-o", "int.npz", "--quiet"]
    proc, lines = _start(args, tmp_path)
    # (from 1 s: the first ~0.7 s, Python importing numpy and the package, is Python's own)
    time.sleep(random.Random(100 + seed).uniform(1.0, 6.0))
    proc.send_signal(signal.SIGINT)
    code = proc.wait(timeout=15)
    proc.reader.join(timeout=5)
    err = "".join(lines)
    assert code == 130, err
    assert "Traceback" not in err and "SystemError" not in err, err
    assert len(lines) == 1 and lines[0].startswith("error: interrupted (SIGINT)"), err


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the pool forks on Linux")
def test_an_interrupt_while_the_pool_starts_ends_the_pool(monkeypatch):
    """A Ctrl-C that comes while the workers are forked (held back, then raised as the
    signals are let through) ends the pool: no worker outlives it."""
    import multiprocessing
    import multiprocessing.context as mpc

    from ekt_transient.sweep import start_pool

    real = mpc.BaseContext.Pool

    def pool_then_interrupt(self, *args, **kwargs):
        pool = real(self, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGINT)      # pending: blocked while the workers fork
        return pool

    monkeypatch.setattr(mpc.BaseContext, "Pool", pool_then_interrupt)
    # Python's own SIGINT handler, whatever a test before this one (in any order) left
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            start_pool(2)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert multiprocessing.active_children() == []
