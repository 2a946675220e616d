# The Hopf bifurcation at the flutter boundary: limit-cycle amplitude against load at
# mu = 0.5 (lam_cr = 41/28 + 0.125 ~ 1.589), finely just past onset, where the
# normal form predicts amplitude ~ coefficient * sqrt(lam - lam_cr)
# (`python -m pipeline hopf --mu 0.5`). Runs near onset settle slowly: long t_end.
study: bifurcation
description: "Limit-cycle amplitude against load at mu = 0.5 (Hopf branch)"
model: {name: ziegler, variant: cubic}
grid:
  lam: {start: 1.45, stop: 2.6, num: 47}
parameters: {mu: 0.5, c: 1.0, kappa: 1.0, beta: 1.0, gamma: 0.0}
initial: {q1_0: 0.01, q2_0: 0.01, v1_0: 0.0, v2_0: 0.0}
solver: {t_end: 2000, t_max: 8000}
classifier: {}  # the defaults of pipeline.classification.classify.Thresholds
refine: {levels: 0}
run: {chunk_size: 16, n_jobs: 2, backend: threads}
