"""Inputs that deserve a word before any work, the help text, and the names of cases
given by flags (the first hour of a new user, issue 24)."""

import pytest
from conftest import GOOD, refused

from ekt_transient.case import case_from_overrides, paper_case


# ------------------------------------------------------------------ inputs
@pytest.mark.parametrize("flags,fragments", [
    (["--M", "0.5", "--theta", "30", "--W", "30"],
     ("case.mass_holdup = 0.5 is outside [1, inf)", "less than one layer of grains")),
    (["--M", "25", "--theta", "30", "--W", "0.5"],
     ("case.wall_spacing = 0.5 is outside [2, inf)", "narrower than two grains")),
    (["--M", "25", "--theta", "30", "--W", "1.99"], ("case.wall_spacing = 1.99",)),
])
def test_less_than_a_grain_is_refused_before_any_work(tmp_path, ekt, flags, fragments):
    out = tmp_path / "s.npz"
    proc = ekt("steady", *flags, "-o", out, "--quiet")
    refused(proc, *fragments)
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("key", ["friction", "wall_friction_constant"])
def test_no_wall_friction_is_refused_with_the_reason(tmp_path, ekt, key):
    path = tmp_path / "mu0.toml"
    path.write_text(GOOD + f"[material]\n{key} = 0\n")
    out = tmp_path / "r.npz"
    for command in ("steady", "run"):
        extra = ("--t-end", "10") if command == "run" else ()
        refused(ekt(command, path, *extra, "-o", out, "--quiet"), f"material.{key} = 0 is outside"
                " (0, inf)", "no steady flow")
        assert not out.exists()


def test_the_smallest_admissible_column_is_accepted():
    case = case_from_overrides({"case.mass_holdup": 1.0, "case.inclination_deg": 30.0,
                                "case.wall_spacing": 2.0})
    assert (case.M, case.W) == (1.0, 2.0)


def test_an_angle_below_one_degree_is_warned_about(ekt):
    proc = ekt("check", "--M", "25", "--theta", "0.5236", "--W", "30")
    assert proc.returncode == 0, proc.stderr
    warning = [line for line in proc.stderr.splitlines() if line.startswith("warning:")]
    assert len(warning) == 1 and "degrees" in warning[0] and "30 deg" in warning[0]
    assert "inclination_deg = 0.5236" in proc.stdout
    assert "warning" not in ekt("check", "--M", "25", "--theta", "1", "--W", "30").stderr


def test_help_says_what_each_value_is(ekt):
    text = ekt("run", "--help").stdout
    for flag, metavar in (("--M", "M"), ("--theta", "DEG"), ("--W", "W"), ("--cells", "N"),
                          ("--t-end", "T")):
        assert f"{flag} {metavar}" in text, flag
    assert " X" not in text.replace("\n", " ")
    assert "--theta-from DEG" in ekt("branch", "--help").stdout
    anim = " ".join(ekt("animate", "--help").stdout.split())
    assert ".npz" in anim and ".nc" in anim


def test_bvp_takes_quiet(ekt, tmp_path):
    # parsed (a bad M is then what is refused, not the flag)
    refused(ekt("bvp", "--M", "0.5", "--theta", "30", "--W", "30", "--quiet", "-o",
                tmp_path / "b.npz"), "case.mass_holdup")


# ------------------------------------------------------------------ names
def test_a_case_from_flags_is_named_from_its_numbers(ekt):
    case = case_from_overrides({"case.mass_holdup": 25.0, "case.inclination_deg": 20.0,
                                "case.wall_spacing": 30.0})
    assert case.name == "M25_theta20_W30" == paper_case(25, 20, 30).name
    assert "# resolved case M25_theta20_W30" in ekt("check", "--M", "25", "--theta", "20",
                                                     "--W", "30").stdout
