# @package _global_
# Scenario fig4_untamed (paper figures: fig4).
# Selects the preset by name only: every value comes from fpirhc.runs.scenarios.SCENARIOS['fig4_untamed']
# (Python is the single source; tests/test_sweep.py checks that composing scenario=fig4_untamed gives exactly it).
scenario: fig4_untamed
