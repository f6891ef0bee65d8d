"""Test session set-up shared by all test files."""
import os

import pytest

# The one place MAVLINK20 is set: pymavlink's mavutil (used by some tests, and by MAVProxy, which the tests
# start as a child process) picks its wire protocol from it when imported. The package itself imports the
# MAVLink 2 dialect modules directly and needs no environment variable.
os.environ.setdefault("MAVLINK20", "1")


@pytest.fixture(scope="session", autouse=True)
def compiled_model():
    """Compile (or load from the on-disk cache) the model's numba functions once, before any test runs, so a
    socket test with a timeout does not spend its first seconds compiling on a clean clone."""
    import numpy as np

    from heli_sitl.model import SimOptions
    from heli_sitl.params import load_params
    from heli_sitl.sim import Simulator, simulate, simulate_batch

    p = load_params()
    for fb in ("rotating", "averaged"):
        o = SimOptions(flybar=fb)
        sim = Simulator(p, o)
        sim.step(np.zeros(4), n=2)
        simulate(p, o, sim.state, np.zeros((2, 4)))
        simulate_batch(p, o, sim.state, np.zeros((1, 2, 4)))
    yield
