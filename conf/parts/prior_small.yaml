# The loop's smaller shape prior on a CPU (42k parameters, 800 steps), composed into a config's
# loop by `bootstrap: {prior: parts/prior_small.yaml}` (a path relative to that config). The code's
# default (mbw.prior.PriorConfig(): 378k parameters, 4000 steps) gives `mbw lift` better 3D, but on
# the detector's candidates in the demo it accepted more wrong joints and took longer
# (docs/benchmarks.md, "The loop (demo)").
seed: 0
model:
  dims: [96, 48, 24]
  bottleneck: 8
training:
  lr: 0.01
  max_steps: 800
  patience: 40
