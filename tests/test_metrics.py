"""Metric definitions on signals with closed-form answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from numpy.testing import assert_allclose

from conftest import PLANTS_DIR
from dtnmpc_cli.metrics import batch_metrics, compute_metrics


def first_order(a=2.0, r=1.0, y0=0.0, T=10.0, dt=1e-3):
    t = np.arange(0.0, T + dt / 2, dt)
    y = r + (y0 - r) * np.exp(-a * t)
    return t, y


def test_first_order_settling_and_rise():
    t, y = first_order()
    m = batch_metrics(t, y[None], np.ones_like(t), np.zeros((1, t.size)))
    assert m["settling_time_s"][0] == pytest.approx(math.log(50) / 2.0, abs=2e-3)  # 2 % band
    assert m["rise_time_s"][0] == pytest.approx(math.log(9) / 2.0, abs=2e-3)
    assert m["overshoot_pct"][0] == 0.0
    assert m["iae"][0] == pytest.approx(0.5, rel=1e-4)      # int e^-2t
    assert m["ise"][0] == pytest.approx(0.25, rel=1e-4)     # int e^-4t


def test_second_order_overshoot_closed_form():
    zeta, wn = 0.3, 2.0
    t = np.arange(0, 20, 1e-4)
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    m = batch_metrics(t, y[None], np.ones_like(t), np.zeros((1, t.size)))
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert m["overshoot_pct"][0] == pytest.approx(expected, rel=1e-4)


def test_regulation_to_zero_uses_step_size():
    # y from pi to 0 with a 5 % undershoot past 0: overshoot is relative to |r - y0| = pi
    t = np.linspace(0, 5, 501)
    y = np.pi * np.exp(-3 * t) - 0.05 * np.pi * np.sin(np.pi * t / 5) ** 8
    m = batch_metrics(t, y[None], np.zeros_like(t), np.zeros((1, t.size)))
    assert m["overshoot_pct"][0] == pytest.approx(100 * np.max(-y) / np.pi, rel=1e-12)


def test_not_settled_when_leaving_band_at_end():
    t = np.linspace(0, 1, 101)
    y = np.ones_like(t)
    y[-1] = 1.5
    m = batch_metrics(t, y[None], np.ones_like(t), np.zeros((1, t.size)), complete=np.array([True]))
    assert np.isnan(m["settling_time_s"][0])


def test_effort_and_umax_use_applied_input_only():
    t = np.linspace(0, 1, 11)
    u = np.full((1, 11), 2.0)
    u[0, -1] = 100.0  # the last sample is not applied
    m = batch_metrics(t, np.ones((1, 11)), np.ones(11), u)
    assert m["u_max_abs"][0] == 2.0
    assert m["effort"][0] == pytest.approx(4.0)


def test_batch_rows_are_independent():
    t, y1 = first_order(a=1.0)
    _, y2 = first_order(a=3.0)
    both = batch_metrics(t, np.stack([y1, y2]), np.ones_like(t), np.zeros((2, t.size)))
    one = batch_metrics(t, y2[None], np.ones_like(t), np.zeros((1, t.size)))
    for k in both:
        assert both[k][1] == pytest.approx(one[k][0], nan_ok=True)


def test_rms_error_du_and_saturation_against_closed_forms():
    t = np.linspace(0.0, 1.0, 101)
    y = np.sin(2 * np.pi * t)[None, :]
    r = np.zeros_like(t)
    u = np.clip(3.0 * np.cos(2 * np.pi * t), -2.0, 2.0)[None, :]
    m = batch_metrics(t, y, r, u, u_ss=np.full(t.shape, 0.5), u_limits=(-2.0, 2.0))
    # RMS of a sine over whole periods at the samples: sqrt(1/2) * sqrt(100/101) (101 samples, one extra zero)
    assert_allclose(m["rms_error"], [np.sqrt(np.mean(np.sin(2 * np.pi * t) ** 2))], rtol=1e-12)
    assert_allclose(m["rms_error"], [np.sqrt(0.5 * 100 / 101)], rtol=1e-12)
    assert_allclose(m["du_max_abs"], [2.5], rtol=1e-12)  # |-2 - 0.5|
    applied = u[0, :-1]
    assert_allclose(m["saturated_share"], [np.mean(np.abs(applied) >= 2.0)], rtol=1e-12)
    # no limits: nothing saturates; no equilibrium input: du not defined
    m2 = batch_metrics(t, y, r, u)
    assert m2["saturated_share"][0] == 0.0 and np.isnan(m2["du_max_abs"][0])


def test_new_metrics_leave_the_existing_ones_unchanged():
    t = np.linspace(0.0, 2.0, 201)
    y = (1 - np.exp(-3 * t))[None, :]
    r = np.ones_like(t)
    u = np.exp(-t)[None, :]
    a = batch_metrics(t, y, r, u)
    b = batch_metrics(t, y, r, u, u_ss=np.zeros_like(t), u_limits=(0.0, 0.9))
    for key in ("settling_time_s", "overshoot_pct", "u_max_abs", "rise_time_s", "iae", "ise", "effort",
                "steady_state_error", "v_max_abs", "rms_error"):
        assert_allclose(a[key], b[key], rtol=0, equal_nan=True)
    assert_allclose(b["du_max_abs"], a["u_max_abs"])  # u_ss = 0
    assert b["saturated_share"][0] == pytest.approx(np.mean(u[0, :-1] >= 0.9))


def test_single_run_metrics_carry_the_new_keys():
    from dtnmpc_cli.analysis import analyse
    from dtnmpc_cli.laws import design_dtnmpc, design_flc
    from dtnmpc_cli.pipeline import load_plant
    from dtnmpc_cli.simulate import simulate
    p = load_plant(PLANTS_DIR / "cart_pendulum.toml")
    a = analyse(p)
    for law in (design_dtnmpc(a), design_flc(a)):
        tr = simulate(p, law, t_final=2.0)
        m = compute_metrics(tr)
        err = tr.y - tr.r
        assert m.rms_error == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-12)
        # the cart pendulum's equilibrium at theta = 0 needs no input: du = u
        assert m.du_max_abs == pytest.approx(m.u_max_abs, rel=1e-9, abs=1e-12)
        assert 0.0 <= m.saturated_share <= 1.0
        assert m.saturated_share == pytest.approx(np.mean((tr.u[:-1] <= p.u_min) | (tr.u[:-1] >= p.u_max)))
