"""The reported metrics and the losses' derivatives, against definitions written here in NumPy
(the module docstring's formulas), not against fitter's own transforms."""
import jax
import numpy as np
import pytest

from fitter.fit.losses import CUBE_EPS, LOSSES, REL_FLOOR, metrics
from fitter.runtime.x64 import x64


def _reference(rho_m, rho_d, cos_i, sa):
    c = cos_i[:, None]
    xm, xd = rho_m * c, rho_d * c
    r = {"ngan": xm - xd, "log": np.log1p(xm) - np.log1p(xd),
         "cuberoot": np.cbrt(np.maximum(xm, 0) + CUBE_EPS) - np.cbrt(np.maximum(xd, 0) + CUBE_EPS),
         "relative": (rho_m - rho_d) / (rho_d + REL_FLOOR), "l2": rho_m - rho_d}
    w = sa[:, None] * np.ones_like(rho_d)
    out = {k: np.sqrt(np.mean(v * v)) for k, v in r.items()}
    out["ngan"] = np.sqrt(np.sum(w * r["ngan"] ** 2) / np.sum(w))
    return out


@pytest.mark.parametrize("n", [1, 300, 20001])  # one bucket, a padded one, several chunks
def test_metrics_are_the_documented_root_mean_squares(n):
    rng = np.random.default_rng(n)
    rho_d = rng.lognormal(-1.0, 2.0, (n, 3))  # 1e-4 to 100 per sr: the cube root's whole range
    rho_m = rho_d * rng.normal(1.0, 0.05, (n, 3))
    cos_i = rng.uniform(0.01, 1.0, n)
    sa = rng.uniform(0.1, 2.0, n)
    got = metrics(rho_m, rho_d, cos_i, sa, np.ones(n, bool))
    want = _reference(rho_m, rho_d, cos_i, sa)
    for name, value in want.items():
        assert got[name] == pytest.approx(value, rel=1e-12), name


def test_masked_samples_do_not_count():
    rng = np.random.default_rng(1)
    rho_d = rng.uniform(0.01, 1.0, (500, 3))
    rho_m = rho_d + rng.normal(0, 0.01, (500, 3))
    keep = rng.random(500) < 0.6
    rho_m[~keep] = 1e6  # wild values where the mask is off
    cos_i, sa = rng.uniform(0.1, 1.0, 500), np.ones(500)
    got = metrics(rho_m, rho_d, cos_i, sa, keep)
    want = _reference(rho_m[keep], rho_d[keep], cos_i[keep], sa[keep])
    for name, value in want.items():
        assert got[name] == pytest.approx(value, rel=1e-12), name


@x64
def _derivatives(loss, rho, c):
    grad = jax.vmap(jax.grad(lambda r, cc: loss.transform(r, cc)))(rho, c)
    return np.asarray(grad), np.asarray(loss.derivative(rho, c))


@pytest.mark.parametrize("name", sorted(LOSSES.names()))
def test_each_losss_derivative_is_its_transforms(name):
    """The derivative propagates sigma into the loss's space (sd of T(rho) = |T'(rho)| sigma)."""
    rng = np.random.default_rng(2)
    rho, c = rng.lognormal(-1.0, 2.0, 400), rng.uniform(0.01, 1.0, 400)
    auto, stated = _derivatives(LOSSES[name], rho, c)
    np.testing.assert_allclose(stated, auto, rtol=1e-12)


def test_the_lm_step_solve_equals_lapack_and_fails_as_it_does():
    """fitter's Cholesky solve (no LAPACK custom call) against NumPy's LAPACK on random positive
    definite systems of the LM's sizes, conditioned up to 1e10; NaN where not positive definite."""
    import jax

    from fitter.fit.lm import spd_solve

    rng = np.random.default_rng(7)
    solve = jax.jit(spd_solve)
    for n in (1, 2, 5, 13, 31):
        for _ in range(5):
            q, _ = np.linalg.qr(rng.normal(size=(n, n)))
            m = (q * np.geomspace(1.0, 1e-10, n)) @ q.T
            m = (m + m.T) / 2
            b = rng.normal(size=n)
            x = np.asarray(solve(m, b))
            ref = np.linalg.solve(m, b)
            # backward error at rounding level, whatever the condition number
            assert np.linalg.norm(m @ x - b) <= 1e-14 * np.linalg.norm(m, 2) * np.linalg.norm(x) * n
            np.testing.assert_allclose(x, ref, rtol=1e-14 * np.linalg.cond(m) * n)
    assert np.isnan(np.asarray(solve(np.array([[1.0, 2.0], [2.0, 1.0]]), np.ones(2)))).all()
