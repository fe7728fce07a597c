import jax.numpy as jnp
import numpy as np

from fitter import geometry
from fitter.io import merl


def random_pairs(rng, n):
    wi = geometry.normalize(rng.normal(size=(n, 3)) * [1, 1, 0] + [0, 0, 1] * rng.uniform(0.05, 2, (n, 1)))
    wo = geometry.normalize(rng.normal(size=(n, 3)) * [1, 1, 0] + [0, 0, 1] * rng.uniform(0.05, 2, (n, 1)))
    return wi, wo


def test_rusinkiewicz_round_trip(rng):
    wi, wo = random_pairs(rng, 5000)
    th, ph, td, pd = geometry.directions_to_rusinkiewicz(wi, wo)
    wi2, wo2 = geometry.rusinkiewicz_to_directions(th, td, pd, ph)
    assert np.abs(wi2 - wi).max() < 1e-12
    assert np.abs(wo2 - wo).max() < 1e-12


def test_angles_round_trip(rng):
    th = rng.uniform(0, np.pi / 2, 2000)
    td = rng.uniform(0, np.pi / 2, 2000)
    pd = rng.uniform(-np.pi + 1e-3, np.pi - 1e-3, 2000)
    wi, wo = geometry.rusinkiewicz_to_directions(th, td, pd)
    th2, ph2, td2, pd2 = geometry.directions_to_rusinkiewicz(wi, wo)
    ok = th > 1e-6  # phi_h, phi_d are undefined at theta_h = 0
    assert np.abs(th2 - th).max() < 1e-12
    assert np.abs(td2 - td).max() < 1e-12
    assert np.abs(pd2 - pd)[ok & (td > 1e-6)].max() < 1e-10
    assert np.abs(ph2[ok]).max() < 1e-10


def test_wo_is_mirror_of_wi_about_h(rng):
    th, td, pd = (rng.uniform(0, np.pi / 2, 1000), rng.uniform(0, np.pi / 2, 1000),
                  rng.uniform(0, np.pi, 1000))
    wi, wo = geometry.rusinkiewicz_to_directions(th, td, pd)
    h = geometry.spherical_to_vector(th, 0 * th)
    assert np.abs(geometry.half_vector(wi, wo) - h).max() < 1e-12
    assert np.abs(geometry.dot(wi, h) - np.cos(td)).max() < 1e-12
    np.testing.assert_allclose(np.linalg.norm(wi, axis=-1), 1, atol=1e-14)


def test_reflect_matches_formula_and_works_in_jax(rng):
    wi, _ = random_pairs(rng, 100)
    n = np.tile([0.0, 0.0, 1.0], (100, 1))
    r = geometry.reflect(wi)
    np.testing.assert_allclose(r, 2 * wi[:, 2:3] * n - wi, atol=1e-15)
    np.testing.assert_allclose(np.asarray(geometry.reflect(jnp.asarray(wi))), r, atol=1e-15)


def test_merl_bin_lookup_at_centres_and_edges():
    th, td, pd = merl.bin_centres()
    i = np.arange(90)
    assert (merl.theta_h_index(th) == i).all()
    assert (merl.theta_d_index(td) == i).all()
    assert (merl.phi_d_index(pd) == np.arange(180)).all()
    # lower edges belong to their bin (reference: floor), just below belongs to the previous one
    edges_h = (i / 90) ** 2 * (np.pi / 2)
    assert (merl.theta_h_index(edges_h[1:] * (1 + 1e-12)) == i[1:]).all()
    assert (merl.theta_h_index(edges_h[1:] * (1 - 1e-9)) == i[1:] - 1).all()
    assert merl.theta_h_index(0.0) == 0 and merl.theta_h_index(-0.1) == 0
    assert merl.theta_h_index(np.pi) == 89 and merl.theta_d_index(2.0) == 89
    # reference formulas, written out independently
    x = np.linspace(0, np.pi / 2, 10001)
    ref_h = np.clip(np.floor(np.sqrt(x / (np.pi / 2)) * 90), 0, 89)
    ref_d = np.clip(np.floor(x / (np.pi / 2) * 90), 0, 89)
    assert (merl.theta_h_index(x) == ref_h).all() and (merl.theta_d_index(x) == ref_d).all()
    # negative phi_d: add pi (reciprocity)
    assert merl.phi_d_index(-np.pi / 2 + 1e-9) == merl.phi_d_index(np.pi / 2 + 1e-9)


def test_merl_grid_directions_are_the_general_maps_bit_for_bit():
    """The loader's directions read each angle's sine and cosine from a table of 90 or 180: they
    must be the general Rusinkiewicz map's, to the last bit, at every bin (chunk edges included)."""
    flat = np.arange(merl.N_BINS)
    wi, wo = merl.grid_directions(flat, chunk=100_003)
    th, td, pd = merl.bin_centres()
    i_th, i_td, i_pd = np.unravel_index(flat, (90, 90, 180))
    wi0, wo0 = geometry.rusinkiewicz_to_directions(th[i_th], td[i_td], pd[i_pd])
    np.testing.assert_array_equal(wi, wi0)
    np.testing.assert_array_equal(wo, wo0)


def test_merl_solid_angles_integrate_to_the_full_measure():
    # integral over theta_h, theta_d in [0, pi/2], phi_d in [0, pi) of 4 cos td sin th sin td
    # = 4 * 1 * (1/2) * pi = 2 pi; midpoint rule on MERL's bins (the function the loader uses)
    total = merl.grid_solid_angles(np.arange(merl.N_BINS)).sum()
    assert abs(total - 2 * np.pi) / (2 * np.pi) < 2e-3
