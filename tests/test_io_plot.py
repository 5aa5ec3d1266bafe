"""`ekt plot`, and the synthetic result the tests of files and figures use (the file
contract itself: tests/test_fileio.py)."""
import numpy as np

from ekt_transient.io import Profile, write_result


def synthetic_result(theta_deg=30.0, W=30.0, n=120, height=50.0, label="synthetic"):
    """A plausible (not solved) profile: hydrostatic p, exponential bed T and u."""
    theta = np.radians(theta_deg)
    z = np.linspace(0.0, height, n)
    delta = 12.0
    nu = np.where(z < delta, 0.587 + 0.012 * (1 - z / delta), 0.55 * np.exp(-(z - delta) / 30))
    m = np.concatenate([[0.0], np.cumsum(0.5 * (nu[1:] + nu[:-1]) * np.diff(z))])
    M = float(m[-1])  # the hold-up of this made-up profile
    p_h = np.sqrt(2) / 36
    p = p_h + np.cos(theta) * (M - m)
    s = p_h * np.tan(theta) + np.sin(theta) * (M - m) * 0.8
    T = 1e-6 * np.exp(np.minimum(z, delta) / 1.4) + 0.02 * np.maximum(z - delta, 0)
    u = 1e-5 * np.exp(z / 2.5) / (1 + np.exp((z - delta) / 2.5)) + np.maximum(z - delta, 0)
    Q = -np.gradient(T, z)
    return Profile(z=z, nu=nu, u=u, T=T, p=p, s=s, Q=Q, m=m, delta=delta, h=z[-1],
                        p_h=p_h, M=M, theta_deg=theta_deg, W=W, converged=True,
                        stats={"steps": 17, "wall_time": 0.25}, label=label)


def test_ekt_plot_draws_overlaid_figure(tmp_path, ekt):
    a = write_result(tmp_path / "a.npz", synthetic_result(label="a"))
    b = write_result(tmp_path / "b.csv", synthetic_result(theta_deg=35, W=20, height=70.0, label="b"))
    for out in ("fig.png", "fig.pdf"):
        proc = ekt("plot", a, b, "-o", tmp_path / out)
        assert proc.returncode == 0, proc.stderr
        data = (tmp_path / out).read_bytes()
        assert data[:4] in (b"\x89PNG", b"%PDF") and len(data) > 10_000


def test_ekt_plot_refuses_bad_input(tmp_path, ekt):
    proc = ekt("plot", tmp_path / "missing.npz", "-o", tmp_path / "f.png")
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    assert not (tmp_path / "f.png").exists()
    a = write_result(tmp_path / "a.npz", synthetic_result())
    proc = ekt("plot", a, "-o", tmp_path / "f.gif")
    assert proc.returncode == 2 and ".png, .pdf or .svg" in proc.stderr
