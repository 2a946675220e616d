# A chain study: the load-damping plane of the follower chain of N = 5 links, the
# lumped Beck column (model.md, second half): equal springs and dampers at every
# joint (kappa = beta = 1), masses 2, 2, 2, 2, 1, no gravity. The load is lam = F l / k
# per link; the column's load p = F L^2 / EI is N^2 lam, so Beck's value p ~ 20 sits
# at lam ~ 20 / N^2 ~ 0.8. For N = 5 the linear boundary (`python -m pipeline boundary`
# for the chain) lies at lam ~ 0.605 undamped (mu = 0) and drops to ~0.348 as soon as
# the joints are damped (the destabilising effect of damping, as for N = 2), rising
# slowly with mu (0.353 at mu = 1, 0.367 at mu = 2). The grid straddles both.
# The slowest mode's period is ~60 s (~5x the two-bar column's): t_end covers ~25 of
# them, and runs still undecided near the boundary are extended up to t_max.
# Cost on two cores: ~30 s with every limit cycle shot and certified (the shooting's
# flow is compiled too: 655 orbits, numba), plus ~40 s once to derive and compile
# the N = 5 kernels (cached on disk). Near the boundary growth and decay are slower
# than the classifier's growth_tol resolves, so a thin band of cells there stays
# undetermined.
study: chain_lambda_mu
description: "Stability map over load lam and joint damping mu of the 5-link follower chain (lumped Beck column)"
model: {name: chain, variant: cubic, n_links: 5}
grid:
  lam: {start: 0.1, stop: 1.0, num: 46}
  mu: {start: 0.0, stop: 2.0, num: 21}
parameters: {c: 1.0, kappa: 1.0, beta: 1.0, gamma: 0.0, eta: 0.0, tip_mass: 0.0, tip_inertia: 0.0}
initial: {q1_0: 0.01, q2_0: 0.01, q3_0: 0.01, q4_0: 0.01, q5_0: 0.01}
solver: {engine: auto, t_end: 1500, t_max: 12000, dt: auto, growth_times: 20}
classifier: {}  # the defaults of pipeline.classification.classify.Thresholds
refine: {levels: 0}
run: {chunk_size: 64, n_jobs: 2, backend: threads}
output: results/chain_lambda_mu.parquet
