# CI smoke study: 3 x 2 points in seconds. It holds the paper's two cases
# (lam 1, mu 0.1: stable; lam 4, mu 2: limit cycle) and lam 15, far beyond the
# flutter boundary lam_cr = 41/28 + mu^2 / (2 c).
study: smoke
description: "CI smoke study: a tiny lam x mu grid for the end-to-end test."
grid:
  lam: {values: [1.0, 4.0, 15.0]}
  mu: {values: [0.1, 2.0]}
solver:
  t_end: 200
run:
  chunk_size: 2
  n_jobs: 1
