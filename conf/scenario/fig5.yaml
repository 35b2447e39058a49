# @package _global_
# Scenario fig5 (paper figures: fig5, fig6).
# Selects the preset by name only: every value comes from fpirhc.runs.scenarios.SCENARIOS['fig5']
# (Python is the single source; tests/test_sweep.py checks that composing scenario=fig5 gives exactly it).
scenario: fig5
