# @package _global_
# Scenario fig5_nonadaptive (paper figures: fig5).
# Selects the preset by name only: every value comes from fpirhc.runs.scenarios.SCENARIOS['fig5_nonadaptive']
# (Python is the single source; tests/test_sweep.py checks that composing scenario=fig5_nonadaptive gives exactly it).
scenario: fig5_nonadaptive
