# @package _global_
# Scenario fig4 (paper figures: fig4).
# Selects the preset by name only: every value comes from fpirhc.runs.scenarios.SCENARIOS['fig4']
# (Python is the single source; tests/test_sweep.py checks that composing scenario=fig4 gives exactly it).
scenario: fig4
