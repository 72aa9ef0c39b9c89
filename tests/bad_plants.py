"""A catalogue of bad plant files: (id, content, text the error must contain).

Each must give exit 2, a message that names the place, no traceback and no
side effect.
"""

from conftest import GOOD


def _sub(old: str, new: str) -> str:
    assert old in GOOD, old
    return GOOD.replace(old, new, 1)


CATALOGUE = [
    ("empty", "", "empty"),
    ("whitespace", "   \n\n ", "empty"),
    ("binary", b"\x00\x01\x02\xff\xfe", "binary"),
    ("not-utf8", b'name = "\xff\xfe"\n', "UTF-8"),
    ("toml-syntax", _sub('dt = 0.01', 'dt = = 0.01'), ":13:"),
    ("toml-unclosed", _sub('h = "x1"', 'h = "x1'), ":11:"),
    ("missing-model", GOOD.split("[model]")[0], "model"),
    ("typo-key", _sub("kh = 10", "kH = 10"), "controllers.dtnmpc.kH"),
    ("typo-table", _sub("[controllers.flc]", "[controllers.flcc]"), "controllers.flcc"),
    ("kh-float", _sub("kh = 10", "kh = 10.5"), "controllers.dtnmpc.kh"),
    ("kh-zero", _sub("kh = 10", "kh = 0"), "controllers.dtnmpc.kh"),
    ("lambda-negative", _sub("lambda = 0.01", "lambda = -1"), "controllers.dtnmpc.lambda"),
    ("rbar-zero", _sub("Rbar = 0.1", "Rbar = 0"), "controllers.dtnmpc.Rbar"),
    ("ty-negative", _sub("Ty = 0.5", "Ty = -0.5"), "controllers.dtnmpc.Ty"),
    ("dt-zero", _sub("dt = 0.01", "dt = 0"), "simulation.dt"),
    ("dt-nan", _sub("dt = 0.01", "dt = nan"), "simulation.dt"),
    ("t-final-small", _sub("t_final = 2.0", "t_final = 0.001"), "t_final"),
    ("x0-length", _sub("x0 = [1.0, 0.0]", "x0 = [1.0]"), "simulation.x0"),
    ("f-length", _sub('f = ["x2", "-k*x1 - x2"]', 'f = ["x2"]'), "model.f"),
    ("two-flc-designs", _sub("gains = [4.0, 4.0]", "gains = [4.0, 4.0]\npoles = [-1, -2]"),
     "controllers.flc"),
    ("no-flc-design", _sub("gains = [4.0, 4.0]", ""), "controllers.flc"),
    ("unknown-name", _sub('"-k*x1 - x2"', '"-kk*x1 - x2"'), "model.f[1]"),
    ("import-injection", _sub('h = "x1"', "h = \"__import__('os').system('touch /tmp/dtnmpc_pwned')\""),
     "model.h"),
    ("attribute", _sub('h = "x1"', 'h = "x1.real"'), "model.h"),
    ("lambda-expr", _sub('h = "x1"', 'h = "(lambda: 1)()"'), "model.h"),
    ("dunder-name", _sub('h = "x1"', 'h = "__builtins__"'), "model.h"),
    ("huge-power", _sub('c = "k/2"', 'c = "9**9**9**9"'), "parameters.c"),
    ("huge-power-state", _sub('h = "x1"', 'h = "x1**(9**9**9)"'), "model.h"),
    ("exp-tower", _sub('c = "k/2"', 'c = "exp(exp(exp(1000)))"'), "parameters.c"),
    ("deep-nesting", _sub('h = "x1"', 'h = "' + "(" * 500 + "x1" + ")" * 500 + '"'), "model.h"),
    ("deep-unary", _sub('h = "x1"', 'h = "' + "-" * 900 + 'x1"'), "model.h"),
    ("long-string", _sub('h = "x1"', 'h = "' + "+".join(["x1"] * 600) + '"'), "model.h"),
    ("div-zero-param", _sub('c = "k/2"', 'c = "k/0"'), "parameters.c"),
    ("nan-param", _sub('c = "k/2"', 'c = nan'), "parameters.c"),
    ("inf-param", _sub('c = "k/2"', 'c = "1e308*1e308"'), "parameters.c"),
    ("log-zero", _sub('c = "k/2"', 'c = "log(0)"'), "parameters.c"),
    ("sqrt-negative", _sub('c = "k/2"', 'c = "sqrt(-1)"'), "parameters.c"),
    ("inf-limit", _sub("reference = 0.0", "reference = 0.0\ndivergence_limit = inf"), "simulation.divergence_limit"),
    ("inf-amplitude", GOOD + "[[simulation.disturbances]]\ntarget = \"input\"\namplitude = -inf\n",
     "simulation.disturbances[0].amplitude"),
    ("bool-value", _sub("dt = 0.01", "dt = true"), "simulation.dt"),
    ("caret-power", _sub('h = "x1"', 'h = "x1^2"'), "model.h"),
    ("state-is-function", _sub('states = ["x1", "x2"]', 'states = ["sin", "x2"]'), "model.states"),
    ("state-is-keyword", _sub('states = ["x1", "x2"]', 'states = ["lambda", "x2"]'), "model.states"),
    ("duplicate-name", _sub('states = ["x1", "x2"]', 'states = ["k", "x2"]'), "model.states"),
    ("time-in-model", _sub('h = "x1"', 'h = "x1 + t"'), "model.h"),
    ("input-in-f", _sub('"-k*x1 - x2"', '"-k*x1 - x2 + u"'), "model.f[1]"),
    ("unknown-function", _sub('h = "x1"', 'h = "eval(x1)"'), "model.h"),
    ("keyword-args", _sub('h = "x1"', 'h = "sin(x=x1)"'), "model.h"),
    ("string-in-expr", _sub('h = "x1"', "h = \"'x1'\""), "model.h"),
    ("subscript", _sub('h = "x1"', 'h = "x1[0]"'), "model.h"),
    ("comparison", _sub('h = "x1"', 'h = "x1 > 0"'), "model.h"),
    ("bad-pole", _sub("gains = [4.0, 4.0]", 'poles = ["-1+", "-2"]'), "controllers.flc.poles[0]"),
    ("gains-count", _sub("gains = [4.0, 4.0]", "gains = [4.0]"), "controllers.flc.gains"),
    ("lie-mode", _sub("Rbar = 0.1", 'Rbar = 0.1\nlie = "fast"'), "controllers.dtnmpc.lie"),
    ("x0-state-name", _sub("x0 = [1.0, 0.0]", 'x0 = ["x1", 0.0]'), "simulation.x0[0]"),
    ("plant-param-unknown", _sub("reference = 0.0", "reference = 0.0\nplant_parameters = { zz = 1.0 }"),
     "simulation.plant_parameters.zz"),
    ("g-zero", _sub('g = ["0", "c"]', 'g = ["0", "0"]'), "model.g"),
    ("name-bad", _sub('name = "test-plant"', 'name = "../../etc/passwd"'), "name"),
]
