# @package _global_
# Scenario free_coupled (paper figures: fig2, fig3).
# Selects the preset by name only: every value comes from fpirhc.runs.scenarios.SCENARIOS['free_coupled']
# (Python is the single source; tests/test_sweep.py checks that composing scenario=free_coupled gives exactly it).
scenario: free_coupled
