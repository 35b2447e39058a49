"""A sweep's jobs composed one at a time, fast, as Hydra would compose them (:class:`Composer`).

Hydra composes a job from the primary config, the group options it selects and its ``key=value`` overrides.
Composing each of 100,000 jobs that way (a deep copy of the whole OmegaConf config each) took 40-60 ms a job.
A :class:`Composer` lets Hydra compose each distinct set of *structural* overrides once (``scenario=``, a
config group choice, a Hydra key), reads the simulation keys and the runner keys off that base, and then
applies a job's plain ``key=value`` overrides directly to the simulation config
(:func:`fpirhc.runs.scenarios.scenario_config`, which types and validates every value as the schema does):
a few hundred microseconds a job. Each distinct override string is parsed once. A job whose overrides need
OmegaConf itself (an interpolation, a nested value) is composed by Hydra in full, as before.
"""
from __future__ import annotations

from typing import Optional

from . import hydra as _hydra
from . import config as _config
from .jobs import JobSpec
from .scenarios import scenario_config
from .provenance import RunIds
from .store import run_id

__all__ = ["Composer", "RUNNER_DEFAULTS", "shown_overrides", "compose_config"]

RUNNER_DEFAULTS = {"store": None, "force": False, "progress": None, "fail_at_horizon": None, "record": "full",
                   "record_every": 1}
_GROUPS = tuple(_config._GROUPS)


def compose_config(config_name: str, overrides: list):
    """Hydra's compose of the sweep's primary config (initialising Hydra on fpirhc's conf/ if it is not)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return compose(config_name, overrides=overrides)
    with initialize_config_dir(str(_hydra.conf_dir()), version_base="1.3", job_name="fpirhc_sweep"):
        return compose(config_name, overrides=overrides)


def shown_overrides(combo) -> list:
    """A job's overrides as the sweep shows them (no Hydra, store or force keys)."""
    return [c for c in combo if not c.startswith(("hydra.", "hydra/", "store=", "force="))]


def _is_structural(o) -> bool:
    """A group choice (scenario=, plant=, hydra/launcher=) or a Hydra key: needs a real composition."""
    k = o.key_or_group
    return k in ("scenario",) + _GROUPS or k == "hydra" or k.startswith(("hydra.", "hydra/")) or o.package is not None


class Composer:
    """``composer(num, combo) -> JobSpec`` for the overrides ``combo`` Hydra launches job ``num`` with.

    ``parser``: Hydra's overrides parser; ``full_only``: every job by a whole Hydra composition (the
    reference the fast path is tested against). Raises :class:`~fpirhc.runs.config.ConfigError` for a job whose config is invalid.
    ``store`` (resolved), ``git_commit`` and ``progress`` are the driver's, for every job.
    """

    def __init__(self, parser, store: Optional[str] = None, git_commit: Optional[str] = None,
                 progress: Optional[bool] = None, full_only: bool = False):
        self.parser, self.full_only = parser, full_only
        self.store, self.git_commit, self.progress = store, git_commit, progress
        self._parsed: dict = {}
        self._bases: dict = {}
        self._flats: dict = {}
        self._memo: Optional[tuple] = None
        """``(combo, parts)`` of the last :meth:`light` call, which :meth:`__call__` of the same job reuses."""

    def seed(self, o) -> None:
        """Register the ``key=value`` strings of sweep override ``o`` as parsed already (Hydra's parser takes about
        a millisecond a string; a 100,000-value axis would cost minutes): each is ``o``'s key with one of its
        values, exactly what parsing the string gives."""
        from hydra.core.override_parser.types import Override, ValueType

        if not o.is_sweep_override() or not o.is_discrete_sweep():
            return
        key = o.get_key_element()
        for text, value in zip(o.sweep_string_iterator(), o.sweep_iterator()):
            line = f"{key}={text}"
            if line not in self._parsed:
                self._parsed[line] = Override(type=o.type, key_or_group=o.key_or_group, value_type=ValueType.ELEMENT,
                                              _value=value, package=o.package, input_line=line)

    def _parse(self, c: str):
        o = self._parsed.get(c)
        if o is None:
            o = self._parsed[c] = self.parser.parse_overrides([c])[0]
        return o

    def _base(self, structural: tuple):
        b = self._bases.get(structural)
        if b is None:
            cfg = compose_config("config", overrides=list(structural))
            scenario, over = _hydra.user_overrides(cfg)
            b = self._bases[structural] = (scenario, over, {**RUNNER_DEFAULTS, **_hydra.runner_options(cfg)})
        return b

    def parts(self, combo) -> tuple:
        """``(scenario, simulation overrides, runner options)`` of a job; None if it needs a full composition."""
        parsed = [(c, self._parse(c)) for c in combo if not c.startswith(("hydra.", "hydra/"))]
        scenario, over, opts = self._base(tuple(c for c, o in parsed if _is_structural(o)))
        over, opts = dict(over), dict(opts)
        for c, o in parsed:
            if _is_structural(o):
                continue
            if o.is_delete() or o.is_sweep_override():
                return None
            value = o.value()
            if isinstance(value, str) and "${" in value:
                return None
            if isinstance(value, dict) or (isinstance(value, list) and any(isinstance(v, (dict, list)) for v in value)):
                return None
            key = o.key_or_group
            if key in RUNNER_DEFAULTS:
                opts[key] = value
            elif value is None:
                over.pop(key, None)  # null: the preset's value
            else:
                over[key] = value
        return scenario, over, opts

    def full(self, combo) -> tuple:
        """:meth:`parts` by a whole Hydra composition (interpolations resolved by OmegaConf)."""
        cfg = compose_config("config", overrides=[c for c in combo if not c.startswith(("hydra.", "hydra/"))])
        scenario, over = _hydra.user_overrides(cfg)
        return scenario, over, {**RUNNER_DEFAULTS, **_hydra.runner_options(cfg)}

    def light(self, num: int, combo, complete, has_runs=None) -> Optional[JobSpec]:
        """A spec without its config (``config=None``, ``combo`` kept) when ``complete(spec)`` says the store
        already has the run: its id comes from the preset's flat config and the job's typed values
        (:func:`fpirhc.runs.config.flat_overrides`) without building or validating the config (a run stored by
        this code passed validation). None when the job needs its full spec (or the fast path does not apply);
        at once (no id computed) when ``has_runs(store path)`` says the job's store holds no run."""
        p = None if self.full_only else self.parts(combo)
        self._memo = (combo, p)
        if p is None:
            return None
        scenario, over, opts = p
        if has_runs is not None and not has_runs(self.store or str(opts.get("store") or "")):
            return None
        try:
            ids = self._flats.get(scenario)
            if ids is None:
                from .scenarios import SCENARIOS
                ids = self._flats[scenario] = RunIds(_config.flatten(SCENARIOS[scenario]))
            rid = ids(_config.flat_overrides(ids.base, over))
        except Exception:  # noqa: BLE001 - the full path says what is wrong
            return None
        spec = self._spec(num, combo, None, rid, opts)
        return spec if complete(spec) else None

    def _spec(self, num, combo, sim, rid, opts) -> JobSpec:
        progress = opts.get("progress") if opts.get("progress") is not None else self.progress
        return JobSpec(num, shown_overrides(combo), sim, rid, self.store or str(opts.get("store") or ""),
                       bool(opts.get("force")), progress, opts.get("fail_at_horizon"), git_commit=self.git_commit,
                       record=str(opts.get("record") or "full"), record_every=int(opts.get("record_every") or 1),
                       combo=list(combo))

    def __call__(self, num: int, combo) -> JobSpec:
        memo, self._memo = self._memo, None
        p = memo[1] if memo is not None and memo[0] is combo else None if self.full_only else self.parts(combo)
        if p is None:
            p = self.full(combo)
        scenario, over, opts = p
        sim = scenario_config(scenario, **over)
        return self._spec(num, combo, sim, run_id(sim), opts)

    def options(self, combo) -> dict:
        p = (None if self.full_only else self.parts(combo)) or self.full(combo)
        return p[2]

