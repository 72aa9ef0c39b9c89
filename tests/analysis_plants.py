"""Plants shared by the analysis tests: one-state plants, plants in scaled units, square MIMO plants."""

from __future__ import annotations

from conftest import PLANTS_DIR, plant_from_text


def one_state(g, f="-x", x0="1.0", h="x", params=""):
    """A plant of one state x, x' = f + g u, y = h, with an FLC section."""
    return plant_from_text(f'''
name = "one"
[parameters]
{params}
[model]
states = ["x"]
input = "u"
f = ["{f}"]
g = ["{g}"]
h = "{h}"
[simulation]
dt = 0.01
t_final = 1.0
x0 = [{x0}]
[controllers.flc]
bessel_settling_time = 1.0
''')


def scaled_plant(states, f, g, h, x_scales, u_scale, t_scale, params=None):
    """The plant in the units x_i = c_i z_i, u = d w, t = tau s (text of a plant file).

    z' = tau C^-1 (f(C z) + g(C z) d w): each state, the input and time get their own unit.
    """
    import re

    def sub(e):
        for s, c in zip(states, x_scales):
            e = re.sub(rf"\b{s}\b", f"({c!r}*{s})", e)
        return e
    fz = [f"({float(t_scale)!r}/{float(c)!r})*({sub(e)})" for e, c in zip(f, x_scales)]
    gz = [f"({float(t_scale * u_scale)!r}/{float(c)!r})*({sub(e)})" for e, c in zip(g, x_scales)]
    par = "".join(f"{k} = {v!r}\n" for k, v in (params or {}).items())
    text = (f'name = "scaled"\n[parameters]\n{par}[model]\nstates = {states!r}\ninput = "u"\n'
            f"f = {fz!r}\ng = {gz!r}\nh = {sub(h)!r}\n[simulation]\ndt = 0.01\nt_final = 1.0\n"
            f"x0 = {[0.0] * len(states)!r}\nreference = 0.0\n[controllers.flc]\n"
            "bessel_settling_time = 1.0\n").replace("'", '"')
    return plant_from_text(text)


_MOTOR = dict(J=1e-5, b=1e-6, K=0.02, R=0.5, L=1e-4)


#: (states, f, g, h, params, controllable, involutive); outputs with rho < n where possible,
#: so that the verdict rests on the rank tests alone (not on the relative degree n).
#: "twin-modes" is uncontrollable through equal coefficients, not through a zero row: once the
#: units are folded into float constants, its exact symbolic rank may come out 2 while the numeric
#: rank is 1, so the verdict may be "not determined" (None), but never "controllable".
UNIT_FAMILY = {
    "dc-motor": (["th", "w", "i"], ["w", "(K*i - b*w)/J", "(-R*i - K*w)/L"], ["0", "0", "1/L"], "i",
                 _MOTOR, True, True),
    "fast-chain": (["x1", "x2", "x3", "x4"], ["a*x2", "a*x3", "a*x4", "0"], ["0", "0", "0", "1"], "x4",
                   {"a": 3000.0}, True, True),
    "nonlinear-involutive": (["x1", "x2", "x3"], ["x2 + x1**2", "a*x3", "0"], ["0", "0", "2 + cos(x1)"],
                             "x2", {"a": 3000.0}, True, True),
    "not-involutive": (["x1", "x2", "x3"], ["x3**2 + x2", "x3", "0"], ["0", "0", "1"], "x2", {}, True, False),
    "motor-with-decoupled-mode": (["th", "w", "i", "x4"], ["w", "(K*i - b*w)/J", "(-R*i - K*w)/L", "-x4"],
                                  ["0", "0", "1/L", "0"], "i", _MOTOR, False, None),
    "twin-modes": (["x1", "x2"], ["-p*x1", "-p*x2"], ["1", "1"], "x1", {"p": 2000.0}, (False, None), True),
}


MIMO_DIR = PLANTS_DIR  # the square MIMO plants ship with the others


def mimo_text(states, inputs, f, g, h, x0, reference=None):
    """The text of a square plant file of several inputs, with an FLC section."""
    ref = "" if reference is None else f"reference = {reference}\n"
    return f'''
name = "mimo-test"
[model]
states = {states!r}
inputs = {inputs!r}
f = {f!r}
g = {g!r}
h = {h!r}
[simulation]
dt = 0.01
t_final = 1.0
x0 = {x0!r}
{ref}[controllers.flc]
bessel_settling_time = 1.0
'''.replace("'", '"')
