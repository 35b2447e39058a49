# @package _global_
# Scenario fig7 (paper figures: fig7, fig8).
# Selects the preset by name only: every value comes from fpirhc.runs.scenarios.SCENARIOS['fig7']
# (Python is the single source; tests/test_sweep.py checks that composing scenario=fig7 gives exactly it).
scenario: fig7
