"""The per-process plant and law cache every study shares (dtnmpc_cli.studies.cache)."""

import numpy as np
import pytest
from conftest import PLANTS_DIR

from dtnmpc_cli.loader import read_plant_text
from dtnmpc_cli.pipeline import load_plant
from dtnmpc_cli.studies import cache
from dtnmpc_cli.studies.basin import basin_map, run_cells
from dtnmpc_cli.studies.montecarlo import run_chunk

PEND = PLANTS_DIR / "pendulum.toml"


def test_one_cache_serves_montecarlo_and_basin(monkeypatch):
    """A plant parsed for one study is reused by the other: the file is parsed once."""
    import numpy as np
    text = read_plant_text(PEND)
    cache.clear()
    builds = []
    real = cache.plant_from_spec  # the cache's own binding: the name it calls
    monkeypatch.setattr(cache, "plant_from_spec", lambda *a, **k: builds.append(1) or real(*a, **k))
    plant, law, mark = cache.compiled_law(text, str(PEND), "flc")
    plant_settings = law.settings
    P = np.array([plant.parameter_values] * 2, dtype=float)
    run_chunk(text, str(PEND), "flc", P, 0.5, None, fingerprint=mark)
    run_cells(text, str(PEND), "flc", np.array([plant_settings.x0, plant_settings.x0]), 0.5, mark)
    assert len(builds) == 1
    assert cache.compiled_law(text, str(PEND), "flc")[1] is law


def test_a_new_plant_replaces_the_cached_one_and_keys_include_the_source():
    text = read_plant_text(PEND)
    other = text.replace("m = 0.104", "m = 0.105") if "m = 0.104" in text else text + "\n# changed\n"
    assert cache.source_key(text, "f") != cache.source_key(other, "f")
    assert cache.source_key(text, "f") != cache.source_key(text, "g")
    a = cache.compiled_law(text, str(PEND), "flc")[1]
    b = cache.compiled_law(other, str(PEND), "flc")[1]
    assert a is not b
    assert cache.compiled_law(other, str(PEND), "flc")[1] is b


def test_a_worker_with_other_code_refuses_in_every_study():
    import numpy as np
    text = read_plant_text(PEND)
    plant, plant_settings = load_plant(PEND)
    with pytest.raises(RuntimeError, match="compiled different code"):
        run_chunk(text, str(PEND), "flc", np.array([plant.parameter_values], dtype=float), 0.5, None,
                  fingerprint="not-the-parent's")
    with pytest.raises(RuntimeError, match="compiled different code"):
        run_cells(text, str(PEND), "flc", np.array([plant_settings.x0]), 0.5, "not-the-parent's")


def test_basin_primes_the_shared_cache():
    m = basin_map(PEND, ["theta=0:1:2"], "flc", t_final=0.5)
    assert m.cells == 2
    key = cache.source_key(read_plant_text(PEND), str(PEND))
    assert cache._ENTRY["key"] == key


@pytest.mark.parametrize("name, override", [
    ("dtnmpc", {"controllers.dtnmpc.lambda": 1e-3}),
    ("flc", {"controllers.flc.poles": [["-3", "-6"], ["-4", "-5"]]}),
])
def test_fingerprint_tells_laws_of_several_inputs_apart(name, override):
    # a worker must be able to tell that it compiled other code than the parent: the fingerprint
    # reads the compiled pieces behind a law of several inputs (and its assembly's weights), not
    # only the wrapper that assembles them, which is the same text for every such law
    from dtnmpc_cli.analysis import analyse
    from dtnmpc_cli.controllers import design
    from dtnmpc_cli.setup import load_plant, with_overrides
    from dtnmpc_cli.studies.cache import fingerprint
    plant, plant_settings = load_plant("two_link_arm")
    other, other_settings = with_overrides(plant_settings, override)
    law, other_law = design(analyse(plant, plant_settings), name), design(analyse(other, other_settings), name)
    assert np.allclose(np.ravel(law.u_d), np.ravel(other_law.u_d))  # u_d alone cannot tell them apart
    assert fingerprint(plant, law) != fingerprint(other, other_law)
    assert fingerprint(plant, law) == fingerprint(plant, design(analyse(plant, plant_settings), name))
