"""Bad input is refused before any work: one line on stderr naming the field and the
allowed range, exit status 2, no traceback, no output file."""
import pytest

from ekt_transient.case import CaseError, case_from_dict, load_case

GOOD = """
[case]
mass_holdup = 25.0
inclination_deg = 30.0
wall_spacing = 30.0
"""

# (name, TOML text, expected fragment of the error line)
BAD_FILES = [
    ("theta too large", GOOD.replace("30.0\nwall", "95\nwall"),
     "case.inclination_deg = 95 is outside (0, 90)"),
    ("theta 90", GOOD.replace("30.0\nwall", "90.0\nwall"), "case.inclination_deg = 90 is outside (0, 90)"),
    ("theta zero", GOOD.replace("30.0\nwall", "0.0\nwall"), "case.inclination_deg = 0 is outside"),
    ("negative mass", GOOD.replace("25.0", "-3.0"), "case.mass_holdup = -3 is outside [1, inf)"),
    ("zero width", GOOD.replace("wall_spacing = 30.0", "wall_spacing = 0"),
     "case.wall_spacing = 0 is outside [2, inf)"),
    ("nan", GOOD.replace("25.0", "nan"), "case.mass_holdup = nan must be a finite number"),
    ("inf", GOOD.replace("25.0", "inf"), "case.mass_holdup = inf must be a finite number"),
    ("string", GOOD.replace("25.0", '"lots"'), "case.mass_holdup = 'lots' must be a number"),
    ("bool", GOOD.replace("25.0", "true"), "case.mass_holdup = True must be a number"),
    ("missing key", GOOD.replace("wall_spacing = 30.0", ""), "missing key case.wall_spacing"),
    ("missing table", "[material]\nfriction = 0.5\n", "missing table [case]"),
    ("unknown key", GOOD + "slope = 3\n", "unknown key case.slope"),
    ("unknown table", GOOD + "[solver]\nx = 1\n", "unknown table [solver]"),
    ("malformed", GOOD + "[material\n", "is not valid TOML"),
    ("restitution > 1", GOOD + "[material]\nrestitution_normal = 1.2\n",
     "material.restitution_normal = 1.2 is outside (0, 1]"),
    ("restitution 0", GOOD + "[material]\nrestitution_normal = 0\n",
     "material.restitution_normal = 0 is outside (0, 1]"),
    ("e_t < -1", GOOD + "[material]\nrestitution_tangential = -1.5\n",
     "material.restitution_tangential = -1.5 is outside [-1, 1]"),
    ("eps = 1", GOOD + "[material]\neffective_restitution = 1.0\n",
     "material.effective_restitution = 1 is outside (0, 1)"),
    ("mu < 0", GOOD + "[material]\nfriction = -0.1\n", "material.friction = -0.1 is outside (0, inf)"),
    ("k_n <= 0", GOOD + "[material]\nstiffness = 0\n", "material.stiffness = 0 is outside (0, inf)"),
    ("nu_c low", GOOD + "[material]\ncritical_volume_fraction = 0.45\n",
     "material.critical_volume_fraction = 0.45 is outside (0.49, 0.64)"),
    ("nu0 >= nu_c", GOOD + "[initial]\nvolume_fraction = 0.6\n",
     "initial.volume_fraction = 0.6 is outside (0, 0.587)"),
    ("nu0 <= 0", GOOD + "[initial]\nvolume_fraction = 0\n", "initial.volume_fraction = 0 is outside"),
    ("T0 <= 0", GOOD + "[initial]\ntemperature = -1\n", "initial.temperature = -1 is outside (0, inf)"),
    ("cells < 10", GOOD + "[numerics]\ncells = 5\n", "numerics.cells = 5 is outside [10, inf)"),
    ("cells fractional", GOOD + "[numerics]\ncells = 50.5\n", "numerics.cells = 50.5 must be an integer"),
    ("normal viscosity bound 0", GOOD + "[numerics]\nnormal_viscosity_max = 0\n",
     "numerics.normal_viscosity_max = 0 is outside (0, inf)"),
    ("table as value", "case = 3\n", "case must be a table"),
    # the [model] table: names from the allowed lists, each option's parameters in range
    ("unknown wall law", GOOD + '[model]\nwall_friction = "coulomb"\n',
     "model.wall_friction = 'coulomb' is not one of: louge, jenkins1992, constant"),
    ("wall law not a name", GOOD + "[model]\nwall_friction = 0.14\n",
     "model.wall_friction = 0.14 is not one of: louge, jenkins1992, constant"),
    ("unknown base", GOOD + '[model]\nbase = "rough"\n',
     "model.base = 'rough' is not one of: adiabatic, bumpy"),
    ("unknown model key", GOOD + "[model]\nroughness = 1\n",
     "unknown key model.roughness; allowed: wall_friction, wall_friction_coefficient, top,"),
    ("bumpiness > 1", GOOD + '[model]\nbase = "bumpy"\nbase_bumpiness = 1.5\n',
     "model.base_bumpiness = 1.5 is outside (0, 1]"),
    ("bumpiness 0", GOOD + "[model]\nbase_bumpiness = 0\n", "model.base_bumpiness = 0 is outside (0, 1]"),
    ("base restitution < 0", GOOD + "[model]\nbase_restitution = -0.2\n",
     "model.base_restitution = -0.2 is outside (0, 1]"),
    ("constant wall friction < 0",
     GOOD + '[model]\nwall_friction = "constant"\nwall_friction_coefficient = -1\n',
     "model.wall_friction_coefficient = -1 is outside (0, inf)"),
    ("model as value", GOOD + 'model = "bumpy"\n', "unknown key case.model"),
    ("parameter of a choice not made", GOOD + "[model]\nbase_bumpiness = 0.7\n",
     "model.base_bumpiness applies only to model.base = 'bumpy' (here 'adiabatic')"),
    ("constant coefficient under louge", GOOD + "[model]\nwall_friction_coefficient = 0.3\n",
     "model.wall_friction_coefficient applies only to model.wall_friction = 'constant'"),
]


@pytest.mark.parametrize("name,text,fragment", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_case_file_is_refused_by_the_cli(tmp_path, ekt, name, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    proc = ekt("check", path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ")
    assert fragment in lines[0]
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize("flags,fragment", [
    (["--M", "25", "--theta", "95", "--W", "30"], "case.inclination_deg = 95 is outside (0, 90)"),
    (["--M", "-1", "--theta", "30", "--W", "30"], "case.mass_holdup = -1 is outside [1, inf)"),
    (["--M", "abc", "--theta", "30", "--W", "30"], "case.mass_holdup = 'abc' must be a number"),
    (["--M", "25", "--theta", "30"], "missing key case.wall_spacing"),
    (["--M", "25", "--theta", "30", "--W", "30", "--cells", "3"], "numerics.cells = 3 is outside"),
    (["--M", "25", "--theta", "nan", "--W", "30"], "case.inclination_deg = nan must be a finite"),
    (["--M", "25", "--theta", "30", "--W", "30", "--model", "top=fixe"],
     "model.top = 'fixe' is not one of: fixed_load, mean_free_path"),
    (["--M", "25", "--theta", "30", "--W", "30", "--model", "top=paper"],
     "model.top = 'paper' is no longer a choice: the lost equation (3.12) has two readings,"
     " 'fixed_load' and 'mean_free_path' (the default 'fixed_load'; 'paper' was"
     " 'mean_free_path')"),
    (["--M", "25", "--theta", "30", "--W", "30", "--model", "top=mean_free_path", "--model",
      "top_load=0.1"],
     "model.top_load applies only to model.top = 'fixed_load' (here 'mean_free_path')"),
    (["--M", "25", "--theta", "30", "--W", "30", "--model", "top=fixed_load", "--model",
      "top_load=0"], "model.top_load = 0 is outside (0, inf)"),
    (["--M", "25", "--theta", "30", "--W", "30", "--model", "top"], "must be KEY=VALUE"),
])
def test_bad_flags_are_refused(ekt, flags, fragment):
    proc = ekt("check", *flags)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and fragment in proc.stderr


def test_unreadable_and_missing_files(tmp_path, ekt):
    proc = ekt("check", tmp_path / "nope.toml")
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    proc = ekt("check", binary)
    assert proc.returncode == 2 and "bin.toml is not a case file (a binary file)" in proc.stderr
    folder = tmp_path / "dir.toml"
    folder.mkdir()
    proc = ekt("check", folder)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1


def test_unknown_command_is_a_clear_usage_error(ekt):
    proc = ekt("frobnicate")
    assert proc.returncode == 2
    assert "invalid choice: 'frobnicate'" in proc.stderr and "Traceback" not in proc.stderr


def test_flags_override_the_file_and_good_files_load(tmp_path, ekt):
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    proc = ekt("check", path, "--theta", "25", "--cells", "400")
    assert proc.returncode == 0, proc.stderr
    assert "inclination_deg = 25.0" in proc.stdout and "cells = 400" in proc.stdout
    case = load_case(path, {"case.wall_spacing": 20.0})
    assert case.W == 20.0 and case.M == 25.0 and case.material.stiffness == 2.94e6
    proc = ekt("check", path, "--model", "top=fixed_load", "--model", "top_load=0.05")
    assert proc.returncode == 0, proc.stderr
    assert "top = 'fixed_load'" in proc.stdout and "top_load = 0.05" in proc.stdout


def test_paper_cases_load(ekt):
    from conftest import RUNS
    files = sorted(RUNS.glob("paper_*.toml"))
    assert len(files) == 3
    got = {(c.M, c.theta_deg, c.W) for c in map(load_case, files)}
    assert got == {(25.0, 30.0, 30.0), (25.0, 25.0, 30.0), (37.0, 35.0, 20.0)}


def test_python_api_raises_case_error():
    with pytest.raises(CaseError, match="case.inclination_deg"):
        case_from_dict({"case": {"mass_holdup": 1, "inclination_deg": 91, "wall_spacing": 3}})
