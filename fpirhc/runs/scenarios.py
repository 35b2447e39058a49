"""The paper's scenarios (docs/DESIGN.md; REPRODUCTION.md) as named presets of :class:`SimulationConfig`.

| scenario | k12 | models | costs | iterations | track | adaptive |
|---|---|---|---|---|---|---|
| free_decoupled / free_coupled (Figs. 2-3) | 0 / 16 | exact | - | - | - | - |
| fig4 / fig4_untamed | 0 | approx = exact | A=1e-2, alpha=6, B_u=0, M=0.1 (untamed: bare power) | 1 | optimized | off |
| fig5_nonadaptive / fig5 (Figs. 5-6) | 16 | Table 1 | as fig4 | 1 (not stated) | estimated | off / on |
| fig7 (Figs. 7-8) | 16 | Table 1 | as fig4, A_F=1, alpha_F=6, B_u=1e4 | 100, J every 10 | estimated | on |
| fig9 (Figs. 9-10) | 16 | Table 1 | A=1e-3, alpha=8, A_F=1e2, alpha_F=6, B_u=1e4, M=0.1 | 21, J every 10 | estimated | on |

Beyond the paper (fig9's settings, a plant of ``plant.dof`` oscillators built from the paper's two by the rule of
:mod:`fpirhc.method.chains`): ``chain`` (order 2; ``plant.dof=2`` is fig9's plant, its numbers bit for bit) and
``third_order`` (the chain with its accelerations lagged by ``plant.tau``, order 3).
"""
from __future__ import annotations

from .config import (ConfigError, CostConfig, OptimizerConfig, PlantConfig, SimulationConfig, TrackingConfig,
                     apply_overrides)
from .validate import validate as _validate_values

__all__ = ["SCENARIOS", "DEFAULT_SCENARIO", "PAPER_FIGURES", "scenario_config", "validate"]

_FIG4_COST = dict(A_c=1e-2, alpha_c=6.0, A_t=1e-2, alpha_t=6.0, A_f=1.0, alpha_f=6.0, B_u=0.0, M=0.1)


def _fig4(tamed: bool, name: str) -> SimulationConfig:
    return SimulationConfig(
        scenario=name, plant=PlantConfig(k12=0.0, model_error=False),
        cost=CostConfig(**_FIG4_COST, tamed=tamed),
        optimizer=OptimizerConfig(iterations=1),
        tracking=TrackingConfig(target="optimized", adaptive=False))


def _fig5(adaptive: bool, name: str) -> SimulationConfig:
    return SimulationConfig(
        scenario=name, cost=CostConfig(**_FIG4_COST),
        optimizer=OptimizerConfig(iterations=1),
        tracking=TrackingConfig(target="estimated", adaptive=adaptive))


SCENARIOS: dict[str, SimulationConfig] = {
    "free_decoupled": SimulationConfig(scenario="free_decoupled", controller="none", T=8.0,
                                       plant=PlantConfig(k12=0.0, model_error=False)),
    "free_coupled": SimulationConfig(scenario="free_coupled", controller="none", T=8.0,
                                     plant=PlantConfig(model_error=False)),
    "fig4": _fig4(True, "fig4"),
    "fig4_untamed": _fig4(False, "fig4_untamed"),
    "fig5_nonadaptive": _fig5(False, "fig5_nonadaptive"),
    "fig5": _fig5(True, "fig5"),
    "fig7": SimulationConfig(scenario="fig7", cost=CostConfig(**{**_FIG4_COST, "A_f": 1.0, "alpha_f": 6.0, "B_u": 1e4}),
                             optimizer=OptimizerConfig(iterations=100, jacobian_every=10)),
    "fig9": SimulationConfig(scenario="fig9"),
    "chain": SimulationConfig(scenario="chain", plant=PlantConfig(name="chain", dof=2)),
    "third_order": SimulationConfig(scenario="third_order", plant=PlantConfig(name="third_order", dof=2)),
}
"""Every preset by name; values are never mutated (overrides make copies)."""

DEFAULT_SCENARIO = "fig9"

PAPER_FIGURES = {
    "fig2": ("free_decoupled", "free_coupled"), "fig3": ("free_decoupled", "free_coupled"),
    "fig4": ("fig4", "fig4_untamed"), "fig5": ("fig5_nonadaptive", "fig5"), "fig6": ("fig5",),
    "fig7": ("fig7",), "fig8": ("fig7",), "fig9": ("fig9",), "fig10": ("fig9",),
}
"""Which scenarios each paper figure draws on."""


def scenario_config(scenario: str = DEFAULT_SCENARIO, **overrides) -> SimulationConfig:
    """The preset ``scenario`` with overrides applied and validated (see :func:`fpirhc.runs.config.apply_overrides`)."""
    if scenario not in SCENARIOS:
        raise ConfigError(f"scenario={scenario!r} unknown; allowed: {', '.join(SCENARIOS)}")
    return validate(apply_overrides(SCENARIOS[scenario], overrides))


def validate(config: SimulationConfig) -> SimulationConfig:
    """:func:`fpirhc.runs.validate.validate` plus the scenario name (a preset, or ``custom``)."""
    if not (config.scenario in SCENARIOS or config.scenario == "custom"):
        raise ConfigError(f"scenario={config.scenario!r} unknown; allowed: {', '.join(SCENARIOS)}")
    return _validate_values(config)
