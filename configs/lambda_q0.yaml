# Load against initial amplitude: does the outcome depend on the initial state, as
# the paper suggests? Both bars start at q0 (log-spaced from 1e-3 to 1.5 rad) at rest;
# below the linear flutter load any dependence on q0 is a nonlinear effect (a
# subcritical Hopf bifurcation would show large orbits for large q0 only).
study: lambda_q0
description: "Outcome over load lam and initial amplitude q1(0) = q2(0) at mu = 0.5"
grid:
  lam: {start: 0.5, stop: 5.0, num: 46}
  q1_0: {start: 0.001, stop: 1.5, num: 24, scale: log}
parameters: {mu: 0.5}
initial: {q2_0: 0.01}
solver: {t_end: 400, t_max: 1600}
run: {chunk_size: 384, n_jobs: 2}
