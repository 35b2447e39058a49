"""fpirhc: fixed-point-iteration-based adaptive receding horizon control (Khan & Tar).

``fpirhc.simulate(scenario="fig9", **overrides) -> Result`` runs one of the paper's scenarios; the
modules follow the blocks of the paper's Fig. 1: :mod:`~fpirhc.plant`, :mod:`~fpirhc.horizon`,
:mod:`~fpirhc.jacobian`, :mod:`~fpirhc.deformation`, :mod:`~fpirhc.optimizer`,
:mod:`~fpirhc.kinematics`, :mod:`~fpirhc.tracking`, :mod:`~fpirhc.closed_loop`, :mod:`~fpirhc.result`.
"""
__version__ = "0.1.0"

from .closed_loop import ClosedLoop, simulate, simulate_config  # noqa: E402
from .config import ConfigError, SimulationConfig  # noqa: E402
from .result import Result, Status  # noqa: E402
from .scenarios import SCENARIOS, scenario_config  # noqa: E402

__all__ = ["__version__", "simulate", "simulate_config", "ClosedLoop", "SimulationConfig", "ConfigError",
           "Result", "Status", "SCENARIOS", "scenario_config"]
