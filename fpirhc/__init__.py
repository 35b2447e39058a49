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

from .method.closed_loop import ClosedLoop  # noqa: E402
from .method.result import Result, Status  # noqa: E402
from .runs.config import ConfigError, SimulationConfig  # noqa: E402
from .runs.scenarios import SCENARIOS, scenario_config  # noqa: E402
from .runs.simulate import simulate, simulate_config  # noqa: E402

__all__ = ["__version__", "simulate", "simulate_config", "ClosedLoop", "SimulationConfig", "ConfigError",
           "Result", "Status", "SCENARIOS", "scenario_config"]
