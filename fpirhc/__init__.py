"""fpirhc: fixed-point-iteration-based adaptive receding horizon control (Khan & Tar).

``fpirhc.simulate(scenario="fig9", **overrides) -> Result`` runs one of the paper's scenarios. The package
has three layers, and data flows one way through them (config -> simulate -> result -> store -> analysis):

- :mod:`fpirhc.method`: the blocks of the paper's Fig. 1 (plant, horizon, Jacobian, deformation, optimizer,
  kinematic block, tracking, closed loop) and the :class:`Result` they produce;
- :mod:`fpirhc.runs`: configuration, scenarios, ``simulate``, the Hydra sweep and the Parquet store;
- :mod:`fpirhc.results`: loading, summaries, claims, figures and the paper's tables.

:mod:`fpirhc.bench` measures speed. ``python -m fpirhc.sweep``, ``python -m fpirhc.paper``,
``python -m fpirhc.analysis`` and ``python -m fpirhc.bench`` are the commands.
"""
__version__ = "0.1.0"

_EXPORTS = {"ClosedLoop": "method.closed_loop", "Result": "method.result", "Status": "method.result",
            "ConfigError": "runs.config", "SimulationConfig": "runs.config", "SCENARIOS": "runs.scenarios",
            "scenario_config": "runs.scenarios", "simulate": "runs.simulate", "simulate_config": "runs.simulate"}
"""The public names and the module each lives in, imported on first use (PEP 562): ``import fpirhc`` and a
sweep's driver, which composes configs and reads the store, do not load numba or the compiled kernels."""

__all__ = ["__version__", "simulate", "simulate_config", "ClosedLoop", "SimulationConfig", "ConfigError",
           "Result", "Status", "SCENARIOS", "scenario_config"]


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
