"""Shared yardsticks of the test suite: how a pseudo-time steady state is compared with the
BVP (or with another steady state), and the tolerances of that comparison."""
import numpy as np

# the steady-vs-BVP tolerances of the BVP issue: p, s relative to their base values; nu
# absolute; T relative above delta + 2 and in the bed; u relative where it moves; delta in
# diameters; integrated quantities relative
LIMITS = dict(p=5e-3, s=5e-3, nu=5e-3, T_flow=0.05, T_bed=0.15, u=0.02, delta=1.0,
              h=0.01, s0=0.01, u_top=0.01, flux=0.01)


def differences(g, b):
    """Differences of profile ``g`` from reference ``b`` on a common z grid (keys of
    :data:`LIMITS`)."""
    z = np.linspace(0.0, min(g.h, b.h), 4000)

    def at(r, key):
        return np.interp(z, r.z, getattr(r, key))

    def temperature(r):
        return np.exp(np.interp(z, r.z, np.log(r.T)))

    Tg, Tb = temperature(g), temperature(b)
    ug, ub = at(g, "u"), at(b, "u")
    moving = ub > 1e-3 * b.u[-1]
    return dict(
        p=np.max(np.abs(at(g, "p") - at(b, "p"))) / b.p[0],
        s=np.max(np.abs(at(g, "s") - at(b, "s"))) / b.s[0],
        nu=np.max(np.abs(at(g, "nu") - at(b, "nu"))),
        T_flow=np.max(np.abs(Tg / Tb - 1)[z > b.delta + 2]),
        T_bed=np.max(np.abs(Tg / Tb - 1)[z < b.delta]),
        u=np.max(np.abs(ug[moving] / ub[moving] - 1)),
        delta=abs(g.delta - b.delta),
        h=abs(g.h / b.h - 1), s0=abs(g.s[0] / b.s[0] - 1), u_top=abs(g.u[-1] / b.u[-1] - 1),
        flux=abs(g.flux / b.flux - 1),
    )


def assert_within_limits(g, b, limits=LIMITS):
    d = differences(g, b)
    for key, limit in limits.items():
        assert d[key] <= limit, (key, d[key], limit)
    return d
