"""The plants a configuration can name, and their sizes and orders (no kernels: the configuration layer reads it).

The plants themselves are built by :mod:`fpirhc.runs.simulate` (the sized ones by :mod:`fpirhc.method.chains`).
"""
from __future__ import annotations

__all__ = ["PLANTS", "SIZED_PLANTS", "MAX_DOF", "plant_order", "plant_dof"]

PLANTS = ("coupled_vdp", "vdp_chain", "vdp", "chain", "third_order")
"""'coupled_vdp': the paper's 2-DoF plant; 'vdp_chain': len(m) oscillators in a chain; 'vdp': one oscillator;
'chain': ``plant.dof`` oscillators built from the lists as a pattern (:mod:`fpirhc.method.chains`); 'third_order':
that chain with its accelerations lagged by ``plant.tau`` (order 3)."""

SIZED_PLANTS = ("chain", "third_order")
"""The plants whose size is ``plant.dof`` (the others take it from their lists)."""

MAX_DOF = 32
"""The largest ``plant.dof`` (the same as :data:`fpirhc.method.chains.MAX_DOF`)."""


def plant_order(name: str) -> int:
    """The order n of plant ``name`` (3 for 'third_order', else 2)."""
    return 3 if name == "third_order" else 2


def plant_dof(p) -> int:
    """The number of degrees of freedom of a :class:`PlantConfig` (``dof`` for the sized plants)."""
    return p.dof if p.name in SIZED_PLANTS else 1 if p.name == "vdp" else len(p.m)
