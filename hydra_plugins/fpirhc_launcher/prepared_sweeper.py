"""Hydra's basic sweeper, minus the second composition of jobs the sweep driver already composed.

Hydra's ``BasicSweeper`` composes every job of a batch once more before launching it
(``validate_batch_is_legal``) to catch bad overrides early. ``python -m fpirhc.sweep`` has already
composed and validated each of them (``fpirhc.runs.prepare.prepare``) and handed them to the launcher;
those batches are not composed again. Any other batch (another app, jobs not handed over) is validated
as Hydra does.
"""
from dataclasses import dataclass
from typing import Dict, Optional, Sequence

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.config_store import ConfigStore


class PreparedSweeper(BasicSweeper):
    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        from fpirhc.runs.launcher import is_prepared

        if not is_prepared(batch):
            BasicSweeper.validate_batch_is_legal(self, batch)


@dataclass
class PreparedSweeperConf:
    _target_: str = "hydra_plugins.fpirhc_launcher.prepared_sweeper.PreparedSweeper"
    max_batch_size: Optional[int] = None
    params: Optional[Dict[str, str]] = None


ConfigStore.instance().store(group="hydra/sweeper", name="fpirhc", node=PreparedSweeperConf, provider="fpirhc")
