"""auvfleet: formations of AUVs that fix position and talk only when surfaced, as a library and a CLI.

The public surface is :data:`__all__` (docs/api.md says what each name does and what
is stable)::

    import auvfleet

    scenario = auvfleet.load_scenario("examples/example3.toml").with_overrides({"mission.epsilon": 10})
    record = auvfleet.simulate(scenario, seed=1)            # a Record
    df = auvfleet.sweep(scenario, grid={"mission.epsilon": [10, 20]}, seeds=20)   # a DataFrame
    auvfleet.plot.formation(record)                          # a matplotlib Axes

Every name loads when first used (PEP 562): each agent and world process imports
``auvfleet.agents...`` or ``auvfleet.world...``, which runs this file first, so it
imports nothing itself (no numpy, pandas, matplotlib or zenoh).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> (module, attribute in it; None: the module itself)
_LAZY: dict[str, tuple[str, str | None]] = {
    "load_scenario": ("auvfleet.scenarios", "load_scenario"),
    "Scenario": ("auvfleet.protocol.scenario", "Scenario"),
    "ScenarioError": ("auvfleet.protocol.scenario", "ScenarioError"),
    "simulate": ("auvfleet.simulation", "simulate"),
    "SimulationInterrupted": ("auvfleet.simulation", "SimulationInterrupted"),
    "Record": ("auvfleet.record", "Record"),
    "AgentResult": ("auvfleet.record", "AgentResult"),
    "sweep": ("auvfleet.sweep", None),  # a package that is callable: auvfleet.sweep(...) is auvfleet.sweep.frame.sweep
    "SweepError": ("auvfleet.sweep.grid", "SweepError"),
    "plot": ("auvfleet.plot", None),
}

__all__ = ["__version__", *_LAZY]

def __getattr__(name: str) -> object:
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'auvfleet' has no attribute {name!r}") from None
    mod = importlib.import_module(module)
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value  # (the next access does not come here)
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
