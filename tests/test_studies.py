"""Every script of studies/ (they write the docs' tables and figures; they are not
timings) runs at its smallest size (``--smoke``) and exits 0 with the rows its docs page
shows, so that a study cannot silently break."""
import re

import pytest
from conftest import ROOT, run_script

STUDIES = ROOT / "studies"
SMOKE = {
    "low_slopes_study": [("--smoke",)],
    "stopping_study": [("--smoke",)],
    "modes_agree": [("--smoke",)],
    "steep_slopes": [("--smoke",)],
}


def test_every_study_has_a_smoke_run():
    assert {p.stem for p in STUDIES.glob("*.py")} == set(SMOKE)


@pytest.mark.slow
@pytest.mark.parametrize("name, args", [(n, a) for n, runs in SMOKE.items() for a in runs],
                         ids=lambda v: v if isinstance(v, str) else " ".join(v))
def test_study_smoke_run(name, args, tmp_path):
    done = run_script(STUDIES / f"{name}.py", *args, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    out = done.stdout
    if name == "low_slopes_study":
        assert re.search(r"^\| dense \| 26 \| 200 \|", out, re.M), out
        assert re.search(r"^\| hot \| 26 \| 200 \|", out, re.M), out
    elif name == "stopping_study":
        assert re.search(r"^\| fixed_load \| 37 \| 30 \| 50 \|", out, re.M), out
        assert "## Fits of tan" in out, out
    elif name == "steep_slopes":
        (row,) = re.findall(r"^\| 25 \| 30 \| 70 \| 2\.75 \|.*$", out, re.M)
        assert row.count("expanding (h = ") == 3, row       # steady, run and sweep agree
    elif name == "modes_agree":
        rows = re.findall(r"^\| \(15, 25, 10\) \|", out, re.M)
        assert len(rows) == 2, out                          # one per top condition
    assert not list(tmp_path.iterdir()), "a smoke run writes nothing into its folder"
