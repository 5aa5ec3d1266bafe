"""The solver commands end to end: outputs, failures, refusals."""
import numpy as np
from conftest import RUNS

from ekt_transient.io import read_result

CASE = RUNS / "paper_M37_theta35_W20.toml"


def test_ekt_steady_writes_the_contract_and_plots(tmp_path, ekt):
    out = tmp_path / "s.npz"
    proc = ekt("steady", CASE, "--cells", 80, "-o", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "delta = " in proc.stdout
    r = read_result(out)
    assert r.converged and r.delta > 0 and len(r.z) == 82
    assert r.stats["steps"] > 0 and r.stats["newton_iterations"] >= r.stats["steps"]
    csv = tmp_path / "s.csv"
    assert ekt("steady", CASE, "--cells", 80, "-o", csv, "--quiet").returncode == 0
    np.testing.assert_allclose(read_result(csv).u, r.u, rtol=1e-12)
    proc = ekt("plot", out, csv, "-o", tmp_path / "f.png")
    assert proc.returncode == 0 and (tmp_path / "f.png").stat().st_size > 10_000


def test_unconverged_steady_says_where_and_writes_nothing(tmp_path, ekt):
    case = tmp_path / "short.toml"
    case.write_text(CASE.read_text().replace("[numerics]", "[numerics]\nmax_steps = 3"))
    out = tmp_path / "s.npz"
    proc = ekt("steady", case, "--cells", 40, "-o", out, "--quiet")
    assert proc.returncode == 1
    line = proc.stderr.strip().splitlines()[-1]
    assert "did not converge" in line and "at cell" in line and "residual per equation" in line
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_solver_commands_refuse_bad_input_before_work(tmp_path, ekt):
    for args, fragment in [
        (("steady", CASE, "--theta", "95"), "case.inclination_deg = 95 is outside (0, 90)"),
        (("steady", CASE, "-o", tmp_path / "x.txt"), "must end in .npz or .csv"),
        (("steady", CASE, "-o", tmp_path / "no" / "x.npz"), "does not exist"),
        (("run", CASE, "--t-end", "-1"), "--t-end = -1 is outside (0, inf)"),
        (("run", CASE, "--t-end", "nan"), "--t-end = nan is outside (0, inf)"),
        (("run", CASE, "--t-end", "1", "--snapshots", "1"), "--snapshots = 1 is outside"),
        (("run", CASE, "--t-end", "1", "--start", tmp_path / "none.npz"), "does not exist"),
        (("run", CASE), "the following arguments are required: --t-end"),
    ]:
        proc = ekt(*args, "-o", tmp_path / "o.npz") if "-o" not in args else ekt(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert proc.stderr.count("\n") == 1 and fragment in proc.stderr, (args, proc.stderr)
    assert not (tmp_path / "o.npz").exists()
