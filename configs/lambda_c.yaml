# Load against stiffness c at fixed damping: c only sets the time scale, so the map
# depends on lam and mu / sqrt(c) alone (model.md); the boundary is
# lam_cr = 41/28 + mu^2 / (2 c). t_end is in seconds, so soft columns (small c)
# need longer runs: t_end covers ~60 slowest periods at c = 0.25.
study: lambda_c
description: "Stability map over load lam and stiffness c at mu = 0.5 (time-scale invariance)"
model: {name: ziegler, variant: cubic}
grid:
  lam: {start: 0.5, stop: 5.0, num: 46}
  c: {start: 0.25, stop: 4.0, num: 25, scale: log}
parameters: {mu: 0.5, kappa: 1.0, beta: 1.0, gamma: 0.0}
initial: {q1_0: 0.01, q2_0: 0.01, v1_0: 0.0, v2_0: 0.0}
solver: {t_end: 800, t_max: 3200}
classifier: {}  # the defaults of pipeline.classification.classify.Thresholds
refine: {levels: 0}
run: {chunk_size: 384, n_jobs: 2, backend: threads}
