# Any folder in the MBW-Zoo layout, with the paper's settings, for a GPU:
#   python -m mbw fit --config conf/zoo.yaml --data.root PATH/TO/FOLDER --trainer.default_root_dir runs/NAME
# (ROOT/images/CAM_<k>/*.jpg, ROOT/annot/CAM_<k>.pkl with manual labels in W_GT)
seed_everything: 0
trainer:
  default_root_dir: runs/zoo
  accelerator: auto
  devices: 1
  precision: bf16-mixed
  log_every_n_steps: 20
bootstrap:  # the MBW loop: iterations, flow, shape prior, selection (BootstrapCallback)
  iterations: 3
  epochs_per_iteration: 10
  predict_batch_size: 128
model:
  class_path: mbw.models.detector.KeypointDetector
  init_args:
    backbone: hrnet_w32
    codec:  # the detector's crop (a multiple of 32) and heatmap sizes (pixels) and target sigma (heatmap pixels)
      input_size: 256
      heatmap_size: 64
      sigma: 2.0
    lr: 0.001
data:
  class_path: mbw.datamodules.MBWZooDataModule
  init_args:
    root: REQUIRED_SET_WITH_--data.root
    batch_size: 32
    num_workers: 4
    samples_per_epoch: 16000
