# The whole study, reproducible with `dvc repro` (install with pip install -e '.[dvc]').
# Every stage runs the real CLI. A sweep stage reads its numbers from its own config
# file (params point into it, so the YAML is the one source of truth) and depends on
# the package code; its Parquet table is the stage output and its label counts a metric.
stages:
  sweep:
    foreach: [lambda_mu, lambda_c, lambda_q0, beta_lambda, bifurcation, smoke]
    do:
      cmd: python -m pipeline sweep configs/${item}.yaml --quiet --metrics results/metrics/${item}.json
      deps:
        - pipeline
      params:
        - configs/${item}.yaml:
            - grid
            - parameters
            - initial
            - solver
      outs:
        - results/${item}.parquet
      metrics:
        - results/metrics/${item}.json:
            cache: false
  plot:
    foreach: [lambda_mu, lambda_c, lambda_q0, beta_lambda, bifurcation, smoke]
    do:
      cmd: python -m pipeline plot results/${item}.parquet --figures-dir results/figures/${item}
      deps:
        - results/${item}.parquet
        - pipeline/report/plots.py
        - pipeline/report/charts.py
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
