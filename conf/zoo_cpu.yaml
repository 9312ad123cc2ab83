# Any folder in the MBW-Zoo layout on a CPU (smaller detector, fewer epochs):
#   python -m mbw fit --config conf/zoo_cpu.yaml --data.root PATH/TO/FOLDER --trainer.default_root_dir runs/NAME
seed_everything: 0
trainer:
  default_root_dir: runs/zoo_cpu
  accelerator: cpu
  devices: 1
  log_every_n_steps: 10
  num_sanity_val_steps: 0
bootstrap:  # the MBW loop: iterations, flow, shape prior, selection (BootstrapCallback)
  iterations: 2
  epochs_per_iteration: 3
  prior:
    # the loop keeps the smaller prior (42k parameters, 800 steps): the default (378k, 4000 steps;
    # better 3D for `mbw lift`) was measured in the demo (conf/demo.yaml) at PCK AUC 0.756 against 0.763 and
    # 13.5 minutes against 9 on the 2-core CPU: on the detector's candidates it accepts more wrong
    # joints (docs/benchmarks.md, "The loop (demo)")
    model:
      dims: [96, 48, 24]
      bottleneck: 8
    training:
      lr: 0.01
      max_steps: 800
      patience: 40
  flow:  # strict: iteration 0 only seeds the detector, so keep few, precise tracks
    backend: lk
    fb_threshold: 0.5
    min_ncc: 0.9
    max_distance: 8
model:
  class_path: mbw.models.detector.KeypointDetector
  init_args:
    backbone: hrnet_tiny_w16
    lr: 0.005
    flip_test: true
data:
  class_path: mbw.datamodules.MBWZooDataModule
  init_args:
    root: REQUIRED_SET_WITH_--data.root
    input_size: 128
    heatmap_size: 32
    sigma: 1.5
    batch_size: 16
    samples_per_epoch: 3200
