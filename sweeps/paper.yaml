# Every paper scenario at its preset settings (Figs. 2-10; DESIGN.md section 6).
#   python -m fpirhc.sweep sweep=paper            # paper settings (T = 8 s free motion, 6 s control)
#   python -m fpirhc.sweep sweep=paper T=0.5      # any override applies on top of each preset
description: every paper scenario (free_decoupled ... fig9) at its preset settings
params:
  scenario: [free_decoupled, free_coupled, fig4, fig4_untamed, fig5_nonadaptive, fig5, fig7, fig9]
