# The loop's smaller shape prior on a CPU (42k parameters, 800 steps; the code's default
# mbw.prior.PriorConfig() has 378k and 4000), composed into a config's loop by
# `bootstrap: {filter: {class_path: mbw.prior.ShapePriorFilter, init_args: {config: parts/prior_small.yaml}}}`
# (a path relative to that config). Why the CPU configs take it: docs/benchmarks.md, "The loop (demo)".
seed: 0
model:
  dims: [96, 48, 24]
  bottleneck: 8
training:
  lr: 0.01
  max_steps: 800
  patience: 40
