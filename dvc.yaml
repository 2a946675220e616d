# The whole study, reproducible with `dvc repro` (install with pip install -e '.[dvc]').
# Every stage runs the real CLI. A sweep stage reads its numbers from its own config
# file (params point into it, so the YAML is the one source of truth: every section
# that changes the numbers, the model, grid, fixed values, solver, classifier and
# refinement, is a param; a section a file leaves out is an absent param and its
# defaults live in the package code, which is a dependency) and depends on the package
# code; its Parquet table is the stage output and its label counts a metric.
stages:
  sweep:
    foreach: [lambda_mu, lambda_c, lambda_q0, beta_lambda, bifurcation, smoke, chain_lambda_mu]
    do:
      cmd: python -m pipeline sweep configs/${item}.yaml --quiet --metrics results/metrics/${item}.json
      deps:
        - pipeline
      params:
        - configs/${item}.yaml:
            - model
            - grid
            - parameters
            - initial
            - solver
            - classifier
            - refine
      outs:
        - results/${item}.parquet
      metrics:
        - results/metrics/${item}.json:
            cache: false
  plot:
    foreach: [lambda_mu, lambda_c, lambda_q0, beta_lambda, bifurcation, smoke, chain_lambda_mu]
    do:
      cmd: python -m pipeline plot results/${item}.parquet --figures-dir results/figures/${item}
      deps:
        - results/${item}.parquet
        - pipeline/report
        - pipeline/analysis
        - pipeline/models
      outs:
        - results/figures/${item}
  verify:
    cmd: python -m pipeline verify herrmann-jong --out results/herrmann_jong.json
    deps:
      - pipeline
    params:
      - configs/herrmann_jong.yaml:
          - undamped
          - damped
          - tolerance
    outs:
      - results/herrmann_jong_undamped.parquet
      - results/herrmann_jong_damped.parquet
    metrics:
      - results/herrmann_jong.json:
          cache: false
  beck:
    cmd: python -m pipeline verify beck --out results/beck.json --figure results/figures/beck.png
    deps:
      - pipeline
    outs:
      - results/figures/beck.png
    metrics:
      - results/beck.json:
          cache: false
