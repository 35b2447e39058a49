# @package _global_
# Scenario fig9 (paper figures: fig9, fig10).
# Selects the preset by name only: every value comes from fpirhc.runs.scenarios.SCENARIOS['fig9']
# (Python is the single source; tests/test_sweep.py checks that composing scenario=fig9 gives exactly it).
scenario: fig9
