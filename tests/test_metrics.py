"""Metric definitions on signals with closed-form answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import PLANTS_DIR
from numpy.testing import assert_allclose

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
    from dtnmpc_cli.controllers import design_dtnmpc, design_flc
    from dtnmpc_cli.pipeline import load_plant
    from dtnmpc_cli.simulate import simulate
    p, ps = load_plant(PLANTS_DIR / "cart_pendulum.toml")
    a = analyse(p, ps)
    for law in (design_dtnmpc(a), design_flc(a)):
        tr = simulate(p, law, t_final=2.0)
        m = compute_metrics(tr)
        err = tr.y - tr.r
        assert m.rms_error == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-12)
        # the cart pendulum's equilibrium at theta = 0 needs no input: du = u
        assert m.du_max_abs == pytest.approx(m.u_max_abs, rel=1e-9, abs=1e-12)
        assert 0.0 <= m.saturated_share <= 1.0
        assert m.saturated_share == pytest.approx(np.mean((tr.u[:-1] <= ps.u_min) | (tr.u[:-1] >= ps.u_max)))


# ---- no step: the output starts at the reference ---------------------------------------------

def _settling_by_hand(t, e, band_abs):
    """The sample after the last one with |e| > band_abs (0 when none), by a plain loop."""
    last = -1
    for k in range(len(e)):
        if not abs(e[k]) <= band_abs:
            last = k
    return t[0] * 0.0 if last < 0 else t[last + 1] - t[0]


@pytest.mark.parametrize("r", [0.0, 0.01, -3.0, 250.0])
def test_zero_step_decaying_oscillation_band_is_two_percent_of_the_largest_excursion(r):
    # y = r + A exp(-a t) sin(w t), starting at r: a disturbance rejected, as in a levitated ball
    A, a, w = 0.014, 1.5, 4.0
    t = np.linspace(0.0, 8.0, 8001)
    e = A * np.exp(-a * t) * np.sin(w * t)
    m = batch_metrics(t, (r + e)[None], np.full_like(t, r), np.zeros((1, t.size)))
    # the largest excursion: the first peak, tan(w t*) = w / a
    ts = math.atan(w / a) / w
    M = A * math.exp(-a * ts) * math.sin(w * ts)
    assert np.max(np.abs(e)) == pytest.approx(M, rel=1e-6)
    settle = m["settling_time_s"][0]
    assert settle == pytest.approx(_settling_by_hand(t, e, 0.02 * np.max(np.abs(e))), abs=1e-12)
    # inside the envelope bound A exp(-a t) <= 0.02 M, and not more than half a period before it
    bound = math.log(A / (0.02 * M)) / a
    assert bound - math.pi / w - 1e-3 <= settle <= bound + 1e-3
    assert np.isnan(m["overshoot_pct"][0]) and np.isnan(m["rise_time_s"][0])


def test_zero_step_settling_is_scale_free():
    t = np.linspace(0.0, 6.0, 601)
    shape = np.exp(-t) * np.sin(3 * t)
    times = [batch_metrics(t, (s * shape)[None], np.zeros_like(t), np.zeros((1, t.size)))["settling_time_s"][0]
             for s in (1e-6, 1.0, 1e6)]
    assert times[0] == times[1] == times[2] > 0


def test_zero_step_run_that_never_moves_is_settled_at_zero():
    t = np.linspace(0.0, 2.0, 201)
    for r in (0.0, 0.01, 7.0):
        for noise in (0.0, 1e-15 * max(1.0, r)):  # rounding noise at rest is not a movement
            y = r + noise * np.sin(50 * t)
            m = batch_metrics(t, y[None], np.full_like(t, r), np.zeros((1, t.size)), complete=np.array([True]))
            assert m["settling_time_s"][0] == 0.0
            assert np.isnan(m["overshoot_pct"][0]) and np.isnan(m["rise_time_s"][0])
            assert abs(m["steady_state_error"][0]) <= 1e-15 * max(1.0, r)


def test_zero_step_run_that_drifts_away_and_ends_offset_is_not_settled():
    t = np.linspace(0.0, 5.0, 501)
    y = 0.01 + 0.003 * (1 - np.exp(-t))  # ends at its largest excursion: outside any 2 % of it
    m = batch_metrics(t, y[None], np.full_like(t, 0.01), np.zeros((1, t.size)), complete=np.array([True]))
    assert np.isnan(m["settling_time_s"][0])
    assert np.isnan(m["overshoot_pct"][0])
    assert m["steady_state_error"][0] == pytest.approx(-0.003 * (1 - math.exp(-5.0)), rel=1e-12)
    # drifts away, comes back to within 2 % of the excursion and stays: settled there
    y2 = 0.01 + 0.003 * np.sin(np.pi * t / 2.5) ** 2 * (t <= 2.5)
    m2 = batch_metrics(t, y2[None], np.full_like(t, 0.01), np.zeros((1, t.size)))
    assert m2["settling_time_s"][0] == pytest.approx(_settling_by_hand(t, y2 - 0.01, 0.02 * 0.003), abs=1e-12)
    assert 2.2 < m2["settling_time_s"][0] <= 2.5


def test_zero_step_single_run_reports_no_overshoot():
    from dtnmpc_cli.simulate import Trajectory
    t = np.linspace(0.0, 8.0, 801)
    y = 0.01 + 0.014 * np.exp(-t) * np.sin(3 * t)
    col = lambda a: a[:, None]  # noqa: E731  one channel: shape (K + 1, 1)
    tr = Trajectory("dtnmpc", t, np.zeros((t.size, 1)), col(np.zeros_like(t)), col(y), col(np.full_like(t, 0.01)),
                    col(np.zeros_like(t)), "ok", "", ("x",), 0.01, 8.0)
    m = compute_metrics(tr)
    assert m.overshoot_pct is None and m.rise_time_s is None
    assert m.settling_time_s == pytest.approx(_settling_by_hand(t, y - 0.01, 0.02 * np.max(np.abs(y - 0.01))),
                                              abs=1e-12)


def test_one_sample_in_the_band_at_the_end_is_not_settled():
    # y = 1 - cos(2 t): an undamped oscillation about r = 1 (e'' + 4 e = 0). Ending the run where
    # it passes through the band (t = 3 pi / 4: cos = 0) leaves only the last samples inside it,
    # which is no evidence that it stays there
    t = np.arange(0, 236) * 0.01  # to 2.35 s, cos(4.70) = -0.012: inside the 2 % band
    y = 1.0 - np.cos(2 * t)
    assert abs(y[-1] - 1.0) <= 0.02 and abs(y[-3] - 1.0) > 0.02  # the last two samples only
    m = batch_metrics(t, y[None], np.ones_like(t), np.zeros((1, t.size)))
    assert np.isnan(m["settling_time_s"][0])


@pytest.mark.parametrize("t_final, settled", [(4.0, False), (4.35, False), (4.36, True), (8.0, True)])
def test_settled_needs_the_last_tenth_of_the_run_in_the_band(t_final, settled):
    # y = 1 - exp(-t): inside the 2 % band from t = ln 50 = 3.912 s on; the run must stay there for
    # 10 % of its length, i.e. settle by 0.9 t_final: t_final >= 3.92 / 0.9 = 4.356 (3.92 the sample)
    t = np.arange(0, int(round(t_final / 0.01)) + 1) * 0.01
    y = 1.0 - np.exp(-t)
    m = batch_metrics(t, y[None], np.ones_like(t), np.zeros((1, t.size)))
    entered = _settling_by_hand(t, y - 1.0, 0.02)
    assert entered == pytest.approx(3.92)
    if settled:
        assert m["settling_time_s"][0] == pytest.approx(entered, abs=1e-12)
    else:
        assert np.isnan(m["settling_time_s"][0])


# ---- the blocked form equals the whole-array form --------------------------------------------

def _random_batch(seed, K1=997, N=9):
    rng = np.random.default_rng(seed)
    t = np.arange(K1) * 0.01
    r = np.where(t < 3.0, 1.0, 1.0 + 0.2 * np.sin(t))
    r[-1] = 1.3
    y = 1.3 + (rng.normal(0, 1, (N, 1)) * np.exp(-t)[None, :] * np.cos(3 * t)[None, :]
               + 0.01 * rng.normal(0, 1, (N, K1)))
    y[0] = 1.3  # no step, never moves
    y[1] = 1.3 + 0.05 * np.exp(-t) * np.sin(4 * t)  # no step, rejected disturbance
    y[2, 500:] = np.nan  # a failed run
    y[3, -1] = np.nan
    u = rng.normal(0, 2, (N, K1))
    u[4, 100:] = np.nan
    v = rng.normal(0, 3, (N, K1))
    u_ss = 0.3 * np.sin(t)
    return t, y, r, u, v, u_ss


@pytest.mark.parametrize("block", [1, 2, 7, 64, 500, 996, 997])
@pytest.mark.parametrize("seed", [0, 1])
def test_blocked_metrics_equal_the_whole_array_ones(block, seed):
    from dtnmpc_cli.metrics import METRIC_NAMES, MetricsAccumulator
    t, y, r, u, v, u_ss = _random_batch(seed)
    complete = np.all(np.isfinite(y), axis=1)
    whole = batch_metrics(t, y, r, u, v, complete=complete, u_ss=u_ss, u_limits=(-2.0, 2.5))
    acc = MetricsAccumulator(y.shape[0], t.size, r[-1], u_limits=(-2.0, 2.5))
    for k in range(0, t.size, block):
        s = slice(k, k + block)
        acc.add(t[s], y[:, s], r[s], u[:, s], v[:, s], u_ss[s])
    blocked = acc.result(complete)
    for key in METRIC_NAMES:
        # maxima, times, counts: exact; sums (iae, ise, effort, rms): per-block sums, last digits
        rtol = 1e-12 if key in ("iae", "ise", "effort", "rms_error") else 0
        assert_allclose(blocked[key], whole[key], rtol=rtol, atol=0, equal_nan=True, err_msg=key)
    assert np.isfinite(whole["settling_time_s"][:2]).all()  # the no-step rows are settled


def test_blocked_metrics_of_a_run_stopped_early_equal_a_nan_tail():
    from dtnmpc_cli.metrics import METRIC_NAMES, MetricsAccumulator
    t, y, r, u, v, u_ss = _random_batch(3)
    y[:, 600:], u[:, 600:], v[:, 600:] = np.nan, np.nan, np.nan
    whole = batch_metrics(t, y, r, u, v, complete=np.zeros(y.shape[0], bool), u_ss=u_ss)
    acc = MetricsAccumulator(y.shape[0], t.size, r[-1])
    for k in range(0, 600, 100):  # the samples after 600 are never given
        acc.add(t[k:k + 100], y[:, k:k + 100], r[k:k + 100], u[:, k:k + 100], v[:, k:k + 100],
                u_ss[k:k + 100])
    blocked = acc.result(np.zeros(y.shape[0], bool))
    for key in METRIC_NAMES:
        assert_allclose(blocked[key], whole[key], rtol=0, equal_nan=True, err_msg=key)


def test_a_failed_runs_input_metrics_count_the_input_it_failed_under(tmp_path):
    """simulate's metrics of a run that ends in a domain error count the last input, held over the
    interval in which the plant failed, as montecarlo's and basin's batch does (they disagreed)."""
    from dtnmpc_cli.batch import simulate_batch
    from dtnmpc_cli.pipeline import simulate_plant
    path = tmp_path / "dom.toml"
    path.write_text('name = "dom"\n[model]\nstates = ["x"]\ninput = "u"\nf = ["-sqrt(x)"]\ng = ["1"]\nh = "x"\n'
                    '[simulation]\ndt = 0.05\nt_final = 3.0\nx0 = [1.0]\nreference = "0.5 - 5*t"\n'
                    '[controllers.flc]\ngains = [3.0]\n')
    run = simulate_plant(path, "flc").runs[0]
    tr = run.trajectory
    assert tr.status == "domain_error"
    last = abs(float(tr.u[-1, 0]))
    assert last == np.nanmax(np.abs(tr.u))  # the input it failed under is the largest
    single = compute_metrics(tr)
    assert single.u_max_abs == last
    batch = simulate_batch(run.law.plant, run.law, n_scenarios=1)
    m = batch.measure(True)
    for key in ("u_max_abs", "du_max_abs", "saturated_share", "v_max_abs"):
        assert getattr(single, key) == pytest.approx(float(m[key][0]), rel=1e-15), key
