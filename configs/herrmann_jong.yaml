# Herrmann & Jong (1965): the damped flutter load, as damping vanishes, is about 70 %
# of the undamped one (Ziegler's paradox). `python -m pipeline verify herrmann-jong`
# runs both sweeps below and locates each critical load between grid points from the
# measured envelope growth rates; the linear check uses the eigenvalues alone.
#
# Each section is an ordinary sweep config. Small initial states keep the runs
# linear, so the measured growth rate is the spectral abscissa.
undamped:
  study: herrmann_jong_undamped
  description: "mu = 0: flutter onset where the two frequencies merge (7/2 - sqrt 2)"
  grid:
    lam: {start: 2.0, stop: 2.2, num: 21}
  parameters: {mu: 0.0}
  initial: {q1_0: 1.0e-14, q2_0: 1.0e-14}
  solver: {t_end: 300, t_max: 300, dt: 0.05}
  run: {chunk_size: 32}
  output: results/herrmann_jong_undamped.parquet
damped:
  study: herrmann_jong_damped
  description: "small mu: the damped boundary 41/28 + mu^2 / (2 c)"
  grid:
    lam: {start: 1.40, stop: 1.53, num: 14}
  parameters: {mu: 0.02}
  initial: {q1_0: 1.0e-3, q2_0: 1.0e-3}
  solver: {t_end: 3000, t_max: 3000, dt: 0.1}
  run: {chunk_size: 32}
  output: results/herrmann_jong_damped.parquet
tolerance:
  linear: 1.0e-6      # relative error allowed on the eigenvalue ratio
  simulation: 5.0e-3  # relative error allowed on the simulated ratio
