"""Local stability against eigenvalues computed by hand."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from conftest import PLANTS_DIR
from dtnmpc_cli.analysis import analyse
from dtnmpc_cli.laws import design_dtnmpc, design_flc
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.stability import local_stability


def test_pendulum_flc_eigenvalues_are_the_designed_poles():
    p = load_plant(PLANTS_DIR / "pendulum.toml")
    st = local_stability(p, design_flc(analyse(p)))
    b = 0.099 / (0.104 * 0.98 ** 2)
    expected = np.roots([1.0, 0.7 + b, 3.0])  # s^2 + (0.7 + b) s + 3 (paper eq. 31's loop)
    assert_allclose(np.sort_complex(st.eigenvalues), np.sort_complex(expected), atol=1e-6)
    assert st.stable


def test_pendulum_dtnmpc_eigenvalues_by_hand():
    # linearised at 0: u = -K x with K from law (20); x'' = -a x - b x' + c u
    p = load_plant(PLANTS_DIR / "pendulum.toml")
    st = local_stability(p, design_dtnmpc(analyse(p)))
    a, b, c = 9.81 / 0.98, 0.099 / (0.104 * 0.98 ** 2), 1 / (0.104 * 0.98 ** 2)
    ty = np.array([1, 0.6, 0.18])
    k = 0.14 * ty[2] * c / (0.14 * ty[2] ** 2 * c ** 2 + 0.02 * 1.4)
    # u = -k (x + 0.6 x' + 0.18 (-a x - b x'))
    K = k * np.array([1 - 0.18 * a, 0.6 - 0.18 * b])
    A = np.array([[0.0, 1.0], [-a - c * K[0], -b - c * K[1]]])
    assert_allclose(np.sort_complex(st.eigenvalues), np.sort_complex(np.linalg.eigvals(A)), atol=1e-5)


def test_time_varying_reference_is_not_linearised(tmp_path):
    from conftest import GOOD
    path = tmp_path / "p.toml"
    path.write_text(GOOD.replace("reference = 0.0", 'reference = "0.5*sin(t)"'))
    p = load_plant(path)
    st = local_stability(p, design_flc(analyse(p)))
    assert st.eigenvalues is None and "varies" in st.note
