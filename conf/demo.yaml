# The built-in demo: a synthetic scene (2 views x 300 frames, 320x240, 1.5% of frames labeled),
# the whole MBW method on a CPU. Run: python -m mbw fit --config conf/demo.yaml
# Results go to runs/demo (override: --trainer.default_root_dir DIR).
seed_everything: 0
trainer:
  default_root_dir: runs/demo
  accelerator: cpu
  devices: 1
  log_every_n_steps: 10
  num_sanity_val_steps: 0
bootstrap:  # the MBW loop: iterations, flow, shape prior, selection (BootstrapCallback)
  iterations: 2
  epochs_per_iteration: 3
  filter:  # the MV-NRSfM shape prior, the smaller one of the CPU configs
    class_path: mbw.prior.ShapePriorFilter
    init_args:
      config: parts/prior_small.yaml
model:
  class_path: mbw.models.detector.KeypointDetector
  init_args:
    backbone: hrnet_lite_w16  # 1.36x hrnet_tiny_w16's crops per CPU-second, same PCK (docs/benchmarks.md)
    head_channels: 64  # the head's hidden 1x1 layer (default: half the backbone's 240 channels)
    codec:  # the detector's crop (a multiple of 32) and heatmap sizes (pixels) and target sigma (heatmap pixels)
      input_size: 128
      heatmap_size: 32
      sigma: 1.5
    lr: 0.005
    flip_test: true
data:
  class_path: mbw.datamodules.SyntheticDataModule
  init_args:
    views: 2
    frames: 300
    width: 320
    height: 240
    scene_seed: 0
    label_fraction: 0.015
    batch_size: 16
    samples_per_epoch: 3200
