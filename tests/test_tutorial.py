"""examples/tutorial.py runs in full from a clean folder (with this checkout's package) and
its table says what the README says: for the paper's three cases the pseudo-time steady
state and the BVP agree, and the DEM-protocol history of its default length reaches the
steady state.  (The other examples run reduced in test_examples.py.)"""
import time

import pytest
from conftest import ROOT, run_script

TUTORIAL = ROOT / "examples" / "tutorial.py"
CASES = ("paper_M25_theta30_W30", "paper_M25_theta25_W30", "paper_M37_theta35_W20")
HEADS = ("δ", "h", "p(0)", "s(0)", "u_top", "flux")


def read_table(path):
    """{(case, method): {column: value}} from the markdown tables of table.md."""
    rows, header = {}, None
    for line in path.read_text().splitlines():
        if not line.startswith("|") or line.startswith("|---"):
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[0] == "case":
            header = cells[2:]
            continue
        rows[(cells[0], cells[1])] = dict(zip(header, map(float, cells[2:])))
    return rows


@pytest.mark.slow
def test_tutorial_runs_and_its_table_agrees(tmp_path, record_property):
    start = time.monotonic()
    done = run_script(TUTORIAL, "--out", tmp_path, cwd=tmp_path)
    seconds = time.monotonic() - start
    record_property("tutorial_seconds", round(seconds, 1))
    print(f"tutorial: {seconds:.1f} s")
    assert done.returncode == 0, done.stderr[-3000:]
    for name in ("table.md", "overview.png", "spacetime.png", "history_vs_steady.png",
                 "history.npz"):
        assert (tmp_path / name).stat().st_size > 0, name
    rows = read_table(tmp_path / "table.md")
    for case in CASES:
        (tr,) = [v for (c, m), v in rows.items() if c == case and m.startswith("pseudo-time")]
        bvp = rows[(case, "BVP")]
        assert set(tr) == set(HEADS) and set(bvp) == set(HEADS)
        for key in ("h", "u_top", "flux"):
            assert abs(bvp[key] / tr[key] - 1) < 0.01, (case, key, tr[key], bvp[key])
        assert abs(bvp["δ"] - tr["δ"]) < 1.0, case   # the bed surface, to about a cell
    # the end of the history (t = 1500) against the steady state on its grid: the dilute
    # top has relaxed, to the 0.1 % the tutorial's comments state
    (gap,) = [v for (c, m), v in rows.items() if m == "history vs steady (rel.)"]
    for key in ("h", "u_top", "flux"):
        assert abs(gap[key]) < 1e-3, (key, gap)
    assert "the history has reached the steady state" in done.stdout
    # the bed appears once the slope has come down (t = 20), within the dense snapshots
    first = float(done.stdout.split("bed first seen at t = ")[1].split(";")[0])
    assert 20.0 < first < 60.0, first
