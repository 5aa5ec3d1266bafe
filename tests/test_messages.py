"""No low-level message reaches a user: a file given where another kind is expected is
named with what it is and the command that takes it; numpy warnings do not leak from the
solvers; the range parser takes descending ranges and says how to write them.  One test
per message."""
import subprocess
import sys
import warnings

import numpy as np
import pytest
from conftest import RUNS, repo_env

from ekt_transient.cli import main
from ekt_transient.sweep import SweepError, parse_values

CASE = RUNS / "paper_M25_theta30_W30.toml"


def one_line(capsys, argv, code=2):
    status = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert status == code, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err.strip()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A steady result, a checkpoint, a pickled .npz, a damaged one and a binary 'case'."""
    folder = tmp_path_factory.mktemp("files")
    assert main(["steady", str(CASE), "--cells", "50", "-o", str(folder / "s.npz"), "--quiet"]) == 0
    assert main(["run", str(CASE), "--cells", "20", "--t-end", "0.2", "--snapshots", "2",
                 "--checkpoint", str(folder / "c.ckpt.npz"), "-o", str(folder / "h.npz"),
                 "--quiet"]) == 0
    np.savez(folder / "pickled.npz", a=np.array([{"x": 1}], dtype=object))
    (folder / "damaged.npz").write_bytes(b"PK\x03\x04" + b"\x00" * 64)
    (folder / "binary.toml").write_bytes(bytes(range(256)))
    return folder


def test_a_result_given_as_a_case(capsys, files):
    err = one_line(capsys, ["steady", files / "s.npz"])
    assert err == (f"error: {files / 's.npz'} is not a case file (a result of ekt steady;"
                   " plot it with ekt plot)")


def test_a_history_and_a_checkpoint_given_as_a_case(capsys, files):
    err = one_line(capsys, ["check", files / "h.npz"])
    assert err.endswith("is not a case file (a history of ekt run; draw it with ekt spacetime"
                        " or ekt animate)")
    err = one_line(capsys, ["steady", files / "c.ckpt.npz"])
    assert err.endswith("is not a case file (a checkpoint of ekt run; continue it with ekt run"
                        " --restart)")


def test_a_binary_file_given_as_a_case(capsys, files):
    err = one_line(capsys, ["steady", files / "binary.toml"])
    assert err == f"error: {files / 'binary.toml'} is not a case file (a binary file)"


def test_a_case_file_given_to_ekt_plot(capsys, files):
    err = one_line(capsys, ["plot", CASE, "-o", files / "x.png"])
    assert err == f"error: {CASE} is not a result file (a case file; run it with ekt steady)"


def test_a_pickled_npz_given_to_ekt_plot(capsys, files):
    err = one_line(capsys, ["plot", files / "pickled.npz", "-o", files / "x.png"])
    assert "holds pickled Python objects, which ekt_transient does not read" in err
    assert "allow_pickle" not in err


def test_a_damaged_npz_given_to_ekt_plot(capsys, files):
    err = one_line(capsys, ["plot", files / "damaged.npz", "-o", files / "x.png"])
    assert f"result file {files / 'damaged.npz'} is a damaged .npz file" in err


def test_a_case_file_given_as_a_history_or_a_checkpoint(capsys, files):
    err = one_line(capsys, ["spacetime", CASE, "-o", files / "x.png"])
    assert err.endswith("is not an .npz history (a case file; run it with ekt steady)")
    err = one_line(capsys, ["run", "--restart", files / "s.npz", "-o", files / "r.npz"])
    assert err.endswith("is not an ekt_transient checkpoint (a result of ekt steady; plot it"
                        " with ekt plot)")


def test_a_bed_too_deep_for_doubles_says_so_without_a_numpy_warning():
    """--M 1e6: the deep-bed route extended ln T linearly and took exp, then log again, of
    a temperature that underflows (divide by zero in log); now it says why no route can
    represent that bed, exit 1."""
    proc = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m", "ekt_transient",
                           "steady", "--M", "1e6", "--theta", "30", "--W", "30", "--quiet",
                           "-o", "never.npz"], capture_output=True, text=True, env=repo_env())
    assert proc.returncode == 1, proc.stderr
    assert "Warning" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert "a bed this deep (M = 1e+06) is beyond double precision" in proc.stderr


def test_a_deep_column_is_graded_without_warnings():
    """The graded column of a deep bed: the Newton polish of the faces stays in [0, M]."""
    import math

    from ekt_transient.column import Column
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for M in (1e5, 1e6, 1e8):
            faces = Column.graded(M, 200, 0.5, math.cos(math.radians(30))).faces
            assert np.all(np.diff(faces) > 0) and faces[-1] == M


def test_descending_ranges():
    assert parse_values("30:20:-1", "--theta") == [float(v) for v in range(20, 31)]
    assert parse_values("20:30:2", "--theta") == [20.0, 22.0, 24.0, 26.0, 28.0, 30.0]
    with pytest.raises(SweepError, match="--theta = 30:20:1: descending: use 30:20:-1$"):
        parse_values("30:20:1", "--theta")
    with pytest.raises(SweepError, match="--theta = 20:30:-1: ascending: use 20:30:1$"):
        parse_values("20:30:-1", "--theta")
    with pytest.raises(SweepError, match="the step of start:stop:step is 0"):
        parse_values("20:30:0", "--theta")


def test_a_descending_range_on_the_command_line(capsys):
    err = one_line(capsys, ["sweep", "--M", "25", "--theta", "30:20:1", "--W", "30"])
    assert err == "error: --theta = 30:20:1: descending: use 30:20:-1"
