"""Methodology validation on the simulated engine: the thesis's chapter-8 study as code.

* :mod:`cellctl.validation.study`: the study grid (speeds x ramp times x smoothing,
  a smoothing study and an asymmetric-ramp case); every case is one closed-loop
  dual-ramp sweep analysed against the simulator's steady-state reference, run in
  parallel on all cores.
* :mod:`cellctl.validation.recommend`: per speed, the shortest ramp time that meets
  the measure of success, the test time it saves (method.md 6) and a campaign snippet.
* :mod:`cellctl.validation.plots`: error over ramp time per speed (thesis Fig. 8.23-8.32).
"""
