# Does the horizon have leverage? (issue 10) Horizon length N x grid spacing horizon_dt x step rule x controller
# x start, on fig9 and fig5: 2 x 4 x 4 x 2 x 2 x 2 = 256 jobs of 3 s. The horizon spans (N - 1) horizon_dt,
# from 5 ms (the paper's N = 6 at 1 ms) to 975 ms (N = 40 at 25 ms).
#   tracking.mode: track = the paper's adaptive tracking of qRealEst; direct = classical RHC (F_opt applied)
#   q0_offset: [0, 0] starts on the nominal (zero force tracks it perfectly); [0.5, -0.5] starts 0.5 m off it
#   python -m fpirhc.sweep sweep=horizon_leverage
#   python analysis/horizon_study.py                 # runs what is missing, plots rms and delay against the span
description: horizon x horizon_dt x rule x tracking.mode x q0_offset on fig9 and fig5, T = 3 s
params:
  scenario: [fig9, fig5]
  +horizon: [6, 10, 20, 40]
  horizon_dt: [0.001, 0.005, 0.01, 0.025]
  optimizer.rule: [transpose, shooting]
  tracking.mode: [track, direct]
  q0_offset: ["[0,0]", "[0.5,-0.5]"]
  T: 3
