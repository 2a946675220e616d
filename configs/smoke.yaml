# CI smoke study: 3 x 2 points in seconds. It holds the paper's two cases
# (lam 1, mu 0.1: stable; lam 4, mu 2: limit cycle) and lam 15, far beyond the
# flutter boundary lam_cr = 41/28 + mu^2 / (2 c).
study: smoke
description: "CI smoke study: a tiny lam x mu grid for the end-to-end test."
model: {name: ziegler, variant: cubic}
grid:
  lam: {values: [1.0, 4.0, 15.0]}
  mu: {values: [0.1, 2.0]}
parameters: {c: 1.0, kappa: 1.0, beta: 1.0, gamma: 0.0}
initial: {q1_0: 0.01, q2_0: 0.01, v1_0: 0.0, v2_0: 0.0}
solver:
  t_end: 200
classifier: {}  # the defaults of pipeline.classification.classify.Thresholds
refine: {levels: 0}
run:
  chunk_size: 2
  n_jobs: 1
