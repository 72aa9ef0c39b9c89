"""Equilibria f(x*) + g(x*) u* = 0, h(x*) = w for one and for several inputs."""

from __future__ import annotations

import tomllib

import numpy as np
from conftest import PLANTS_DIR

from dtnmpc_cli.equilibrium import equilibrium_inputs, find_equilibrium
from dtnmpc_cli.pipeline import load_plant

MIMO_DIR = PLANTS_DIR  # the square MIMO plants ship with the others


def test_quadruple_tank_equilibrium_by_hand():
    """At rest each outflow a_i sqrt(2 g h_i) equals the inflow: a 2 x 2 linear system for the pump
    voltages, then the upper levels from their own balance (Johansson 2000, sec. II)."""
    path = MIMO_DIR / "quadruple_tank_minphase.toml"
    prm = tomllib.loads(path.read_text())["parameters"]
    p, ps = load_plant(path)
    w = [12.4, 12.7]
    x, u = find_equilibrium(p, w)
    g1, g2, k1, k2, grav = prm["gam1"], prm["gam2"], prm["k1"], prm["k2"], prm["grav"]
    q = [prm["a1"] * np.sqrt(2 * grav * w[0]), prm["a2"] * np.sqrt(2 * grav * w[1])]
    v = np.linalg.solve([[g1 * k1, (1 - g2) * k2], [(1 - g1) * k1, g2 * k2]], q)
    np.testing.assert_allclose(u, v, rtol=1e-9)
    h3 = ((1 - g2) * k2 * v[1] / prm["a3"]) ** 2 / (2 * grav)
    h4 = ((1 - g1) * k1 * v[0] / prm["a4"]) ** 2 / (2 * grav)
    np.testing.assert_allclose(x, [w[0], w[1], h3, h4], rtol=1e-9)
    assert u.shape == (2,)


def test_two_link_arm_equilibrium_holds_gravity():
    """At rest tau = G(q): tau2 = m2 lc2 grav cos(q1 + q2), tau1 adds (m1 lc1 + m2 l1) grav cos q1."""
    p, ps = load_plant(MIMO_DIR / "two_link_arm.toml")
    x, u = find_equilibrium(p, [-0.5, 0.8])
    np.testing.assert_allclose(x, [-0.5, 0.8, 0.0, 0.0], atol=1e-9)
    grav = 9.81
    np.testing.assert_allclose(u, [(0.5 + 1.0) * grav * np.cos(-0.5) + 0.5 * grav * np.cos(0.3),
                                   0.5 * grav * np.cos(0.3)], rtol=1e-9)


def test_mimo_equilibrium_inputs_along_a_reference():
    p, ps = load_plant(MIMO_DIR / "two_link_arm.toml")
    w = np.array([[-0.5, 0.8], [-0.4, 0.8], [-0.3, 0.7]])
    u, misses = equilibrium_inputs(p, w)
    assert misses == 0 and u.shape == (3, 2)
    for row, wk in zip(u, w):
        np.testing.assert_allclose(row, find_equilibrium(p, wk)[1], rtol=1e-9)


def test_single_input_equilibrium_keeps_its_shapes():
    p, ps = load_plant(PLANTS_DIR / "two_tank.toml")
    x, u = find_equilibrium(p, 0.5)
    assert isinstance(u, float) and x.shape == (p.n,)
    us, misses = equilibrium_inputs(p, np.array([0.5, 0.5]))
    assert us.shape == (2,) and misses == 0
    np.testing.assert_allclose(us, u, rtol=1e-12)
