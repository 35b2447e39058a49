"""Every numeric config key is checked finite (and in its range) before anything runs: in ``fpirhc.simulate`` /
``scenario_config`` / ``validate`` (ConfigError, one line naming the key) and in ``python -m fpirhc.sweep``
(exit 2, one line on stderr, the store untouched).

The keys are walked from the schema itself (``flatten(SimulationConfig())``), so a key added later is covered
without new test code."""
from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys

import pytest

import fpirhc
from fpirhc.runs import config as C
from fpirhc.runs import validate as V
from fpirhc.runs.config import ConfigError, SimulationConfig, flatten
from fpirhc.runs.scenarios import scenario_config

BAD = (math.nan, math.inf, -math.inf)


def _numeric_keys() -> dict:
    """{dotted key: default value} of every int, float or list-of-float key, read off the defaults."""
    out = {}
    for k, v in flatten(SimulationConfig()).items():
        if isinstance(v, bool) or isinstance(v, str):
            continue
        if isinstance(v, (int, float)) or (isinstance(v, list) and all(isinstance(x, (int, float)) for x in v)):
            out[k] = v
    return out


KEYS = _numeric_keys()


def _bad_values(key):
    """The bad values to try for ``key``: the scalar itself, or a list with one entry replaced."""
    default = KEYS[key]
    if isinstance(default, list):
        vals = []
        for b in BAD:
            vals.append([b] + list(default[1:]))
            vals.append(list(default[:-1]) + [b])
        return vals
    return list(BAD)


CASES = [(k, v) for k in KEYS for v in _bad_values(k)]


def _ids(case):
    k, v = case
    return f"{k}={v}"


def test_the_walk_covers_the_schema():
    assert len(KEYS) >= 40  # SimulationConfig, plant, cost, optimizer, tracking
    for k in ("horizon", "T", "dt", "bound", "q0_offset", "plant.m", "plant.k12", "cost.M", "cost.A_c",
              "optimizer.iterations", "optimizer.dx", "optimizer.lm_mu", "tracking.Lambda", "tracking.t_switch"):
        assert k in KEYS, k
    assert set(C.numeric_keys()) == set(KEYS)  # the checker walks the same keys


@pytest.mark.parametrize("case", CASES, ids=[_ids(c) for c in CASES])
def test_non_finite_value_rejected_by_scenario_config(case):
    key, value = case
    with pytest.raises(ConfigError) as e:
        scenario_config("fig9", **{key: value})
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(key), msg
    assert "finite" in msg or "integer" in msg, msg


@pytest.mark.parametrize("key", list(KEYS))
def test_non_finite_value_rejected_by_simulate(key):
    for value in _bad_values(key):
        extra = {} if key == "T" else {"T": 0.01}
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            fpirhc.simulate("fig9", **{**extra, key: value})


@pytest.mark.parametrize("key", list(KEYS))
def test_non_finite_value_in_a_built_config_rejected_by_validate(key):
    """A config built directly (not through apply_overrides) is checked by validate / simulate_config."""
    group, _, name = key.rpartition(".")
    for value in _bad_values(key):
        cfg = SimulationConfig()
        try:
            if group:
                sub = dataclasses.replace(getattr(cfg, group), **{name: value})
                cfg = dataclasses.replace(cfg, **{group: sub})
            else:
                cfg = dataclasses.replace(cfg, **{name: value})
        except ValueError:  # the settings class itself refused it (its own range check): also before launch
            continue
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            V.validate(cfg)
        with pytest.raises(ConfigError):
            fpirhc.simulate_config(cfg)


@pytest.mark.parametrize("key, value", [("cost.M", math.inf), ("T", math.inf), ("tracking.Lambda", math.inf),
                                        ("cost.A_c", math.inf), ("plant.k12", math.nan), ("optimizer.D", -math.inf)])
def test_the_reported_cases_fail_before_running(key, value):
    """Issue 13: these ran (or failed at run time, or were recorded as diverged / ok)."""
    with pytest.raises(ConfigError, match=r"must be a finite number"):
        fpirhc.simulate("fig9", **{key: value})


@pytest.mark.parametrize("key, value, match", [
    ("plant.sigma", 0.5, "plant.sigma"), ("plant.factor_sigma", 0.5, "plant.factor_sigma"),
    ("plant.factor_m", [-0.5, 1.2], "plant.factor_m"), ("optimizer.lm_mu", -1.0, "optimizer.lm_mu"),
])
def test_ranges_the_method_would_reject_at_run_time(key, value, match):
    with pytest.raises(ConfigError, match=match):
        scenario_config("fig9", **{key: value})


def test_ranges_leave_valid_values_alone():
    assert scenario_config("fig9", **{"plant.sigma": 0.5, "plant.k12": 0.0}).plant.sigma == 0.5  # uncoupled
    assert scenario_config("fig9", **{"plant.factor_m": [-0.5, 1.2], "plant.model_error": False}).plant.model_error is False
    assert scenario_config("fig9", **{"optimizer.lm_mu": 0.0}).optimizer.lm_mu == 0.0


# ------------------------------------------------------------------ the sweep: exit 2, one line, store untouched

SWEEP_SAMPLE = [("cost.M", "inf"), ("T", "inf"), ("tracking.Lambda", "inf"), ("cost.A_c", "inf"), ("dt", "-inf"),
                ("optimizer.dx", "nan"), ("horizon", "inf"), ("plant.m", "[1.0,inf]"), ("q0_offset", "[nan,0]")]


@pytest.mark.parametrize("key, value", SWEEP_SAMPLE)
def test_sweep_rejects_non_finite_values(tmp_path, capsys, key, value):
    from fpirhc.runs import sweep

    store = tmp_path / "store"
    arg = f"+{key}={value}" if key == "horizon" else f"{key}={value}"
    code = sweep.main([arg, f"store={store}"])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and key in lines[0], err
    assert "job(s)" not in out  # no job was announced, none started
    assert not store.exists()


@pytest.mark.slow
def test_sweep_cli_rejects_inf_in_a_subprocess(tmp_path):
    store = tmp_path / "store"
    proc = subprocess.run([sys.executable, "-m", "fpirhc.sweep", "cost.M=inf", f"store={store}"],
                          capture_output=True, text=True, timeout=300, env={**os.environ, "MPLBACKEND": "Agg"},
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "cost.M=inf" in proc.stderr, proc.stderr
    assert not store.exists() and not (tmp_path / "multirun").exists()


# ------------------------------------------------------------------------------------------ issue 28: ranges
# Each value ran without a word on main (measured with prepare() at e96b3f3); now one line naming the key.
RANGE_CASES = [
    ({"q0_offset": [1, 2, 3]}, "q0_offset has 3 entries; allowed: 2"),
    ({"plant.k": [10, 15, 99]}, "plant.k has 3 entries; allowed: 2, as plant.m"),
    ({"tracking.A": -1.0}, "tracking.A=-1.0 must be > 0"),
    ({"tracking.A": 0.0}, "tracking.A=0.0 must be > 0"),
    ({"plant.k12": -16.0}, "plant.k12=-16.0 must be >= 0"),
    ({"plant.k": [-10, -15]}, "plant.k=[-10.0, -15.0] must be >= 0"),
    ({"plant.b": [-1, -1]}, "plant.b=[-1.0, -1.0] must be >= 0"),
    ({"plant.a": [-0.4, 0.5]}, "plant.a=[-0.4, 0.5] must be >= 0"),
    ({"plant.factor_k": [-1, -1]}, "plant.factor_k=[-1.0, -1.0] must be >= 0"),
    ({"plant.sigma": -1.2, "plant.k12": 0.0}, "plant.sigma=-1.2 must be > 0"),
    ({"optimizer.D": -5.0}, "optimizer.D=-5.0 makes the deformation's slope"),
    ({"cost.alpha_c": 1e300}, "cost.alpha_c=1e+300 with cost.A_c=0.001 gives a value beyond float64"),
    ({"cost.B_u": 1e308}, "cost.B_u=1e+308 gives ~1e309"),
    ({"q0_offset": [1e308, 0.0]}, "q0_offset=[1e+308, 0.0] starts outside bound=1000"),
    ({"tracking.Lambda": 1e300}, "tracking.Lambda=1e+300 x dt=0.001"),
    ({"T": 1e12}, "T=1e+12 with dt=0.001"),
    ({"horizon": 100000, "T": 200.0}, "horizon=100000 (599988 unknowns a horizon"),
    ({"optimizer.iterations": 100_000_000}, "optimizer.iterations=100000000 x 1.5e+03 horizons"),
]


@pytest.mark.parametrize("over,msg", RANGE_CASES, ids=[str(o) for o, _ in RANGE_CASES])
def test_out_of_range_values_are_refused_naming_the_key(over, msg):
    with pytest.raises(ConfigError) as e:
        scenario_config("fig9", **over)
    text = str(e.value)
    assert msg in text and "\n" not in text, text


def test_the_ranges_keep_every_preset_and_the_shipped_sweeps_values():
    """The presets, the sized plants at D = 1 (their pattern of two cut), and the range ends that are allowed."""
    from fpirhc.runs.scenarios import SCENARIOS

    for name in SCENARIOS:
        scenario_config(name)
    scenario_config("chain", **{"plant.dof": 1})  # dof_order.yaml's D = 1: the lists are a pattern of 2
    scenario_config("chain", **{"plant.dof": 5, "q0_offset": [0.1]})
    scenario_config("fig9", **{"plant.k12": 0.0, "plant.b": [0.0, 0.0], "optimizer.D": -0.3,
                               "tracking.Lambda": 1999.0, "cost.alpha_c": 4.0, "q0_offset": [0.5, -0.5]})
    scenario_config("fig4_untamed")


def test_run_needs_scales_with_the_records_and_the_horizon():
    """Doubling T about doubles the estimate (records dominate at N = 6); a tenfold horizon adds at least the
    three dense x-by-x float64 matrices of its 3 K D unknowns (J, J^T J, the eigen workspace)."""
    from fpirhc.runs.validate import run_needs

    base = scenario_config("fig9", T=1.0)
    a, _ = run_needs(base)
    b, _ = run_needs(scenario_config("fig9", T=2.0))
    assert 1.5 * a < b < 2.1 * a
    c, _ = run_needs(scenario_config("fig9", T=1.0, horizon=60))
    assert c - a > 0.9 * 3 * 8 * ((3 * 58 * 2) ** 2 - (3 * 4 * 2) ** 2)


def test_n_jobs_is_capped_at_what_the_machine_can_run():
    from fpirhc.runs.validate import max_workers, n_jobs_problem

    most = max_workers()
    assert 1 <= most <= 8 * (os.cpu_count() or 1)
    assert n_jobs_problem(most) == "" and n_jobs_problem(-1) == ""
    why = n_jobs_problem(1_000_000)
    assert why.startswith("hydra.launcher.n_jobs=1000000 is more workers") and f"1..{most}" in why


def test_n_jobs_is_not_capped_at_this_machine_when_a_dask_scheduler_runs_the_jobs():
    """With ``hydra.launcher.address`` the cluster's workers run the jobs and n_jobs starts nothing here: the cap
    of this machine does not apply (it still does to a local dask cluster and to the fork pool)."""
    from fpirhc.runs.prepare import SweepError, plan
    from fpirhc.runs.validate import max_workers

    big = f"hydra.launcher.n_jobs={max_workers() + 1}"
    for args in ([big], [big, "hydra.launcher.backend=dask"]):
        with pytest.raises(SweepError, match="more workers than this machine can run"):
            plan(args, full_check=0)
    sp = plan([big, "hydra.launcher.backend=dask", "hydra.launcher.address=tcp://10.0.0.1:8786"], full_check=0)
    assert sp.count == 1
