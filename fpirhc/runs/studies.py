"""Where a search's Optuna study lives: ``<store>/studies/<name>.db`` (SQLite), and how it is resumed.

:func:`resume` (before a search starts): the trials the stored study already finished, with the trials a
killed driver left RUNNING failed and their parameters enqueued, so that they are asked again first.
"""
from __future__ import annotations

from pathlib import Path

from .prepare import SweepError

__all__ = ["studies_dir", "study_storage", "load_study", "resume"]


def studies_dir(store) -> Path:
    return Path(store) / "studies"


def study_storage(store, name: str) -> str:
    """The SQLite storage URL of study ``name`` of ``store``: ``<store>/studies/<name>.db``."""
    return f"sqlite:///{(studies_dir(store) / f'{name}.db').absolute()}"


def load_study(storage: str, name: str):
    """The stored Optuna study, or None if there is none of that name."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        return optuna.load_study(study_name=name, storage=storage)
    except KeyError:
        return None


def resume(storage: str, name: str, metrics: list, directions: list, fix: bool = True) -> tuple:
    """``(finished, all)`` trials of the stored study; its stale running trials asked again (enqueued) if
    ``fix`` (not for ``--help``: a study running meanwhile keeps its trials)."""
    from optuna.trial import TrialState

    path = storage[len("sqlite:///"):] if storage.startswith("sqlite:///") else None
    if path is not None and not Path(path).is_file():
        return 0, 0
    study = load_study(storage, name)
    if study is None:
        return 0, 0
    have = [d.name.lower() for d in study.directions]
    if have != directions or study.user_attrs.get("objective", metrics) != metrics:
        raise SweepError(f"study {name!r} in {storage} optimises {study.user_attrs.get('objective')} ({have}), "
                         f"not {metrics} ({directions}); set another hydra.sweeper.study_name")
    done, trials = 0, study.get_trials(deepcopy=False)
    for t in trials:
        if t.state == TrialState.RUNNING and fix:  # a killed study's trial: failed, and asked again first
            study._storage.set_trial_state(t._trial_id, TrialState.FAIL)
            study.enqueue_trial(dict(t.params))
        elif t.state in (TrialState.COMPLETE, TrialState.PRUNED):
            done += 1
    return done, len(trials)
