# Load against initial amplitude: does the outcome depend on the initial state, as
# the paper suggests? Bar 1 starts at q1(0) (log-spaced from 1e-3 to 1.5 rad), bar 2
# vertical, both at rest. Below the linear flutter load any dependence on q1(0) is a
# nonlinear effect (a subcritical Hopf bifurcation would show large orbits for large
# q1(0) only); above it, large initial states may escape where small ones settle.
study: lambda_q0
description: "Outcome over load lam and initial angle q1(0) of bar 1 at mu = 0.5"
model: {name: ziegler, variant: cubic}
grid:
  lam: {start: 0.5, stop: 5.0, num: 46}
  q1_0: {start: 0.001, stop: 1.5, num: 24, scale: log}
parameters: {mu: 0.5, c: 1.0, kappa: 1.0, beta: 1.0, gamma: 0.0}
initial: {q2_0: 0.0, v1_0: 0.0, v2_0: 0.0}
solver: {t_end: 400, t_max: 1600}
classifier: {}  # the defaults of pipeline.classification.classify.Thresholds
refine: {levels: 0}
run: {chunk_size: 384, n_jobs: 2, backend: threads}
