# A category added by subclassing a DataModule (mbw/datamodules/dlc.py): a DeepLabCut project
# with one video and one labels CSV per view.
#   python -m mbw fit --config conf/examples/deeplabcut.yaml \
#     --data.videos '[cam1.mp4, cam2.mp4]' --data.labels '[CollectedData_cam1.csv, CollectedData_cam2.csv]'
seed_everything: 0
trainer:
  default_root_dir: runs/deeplabcut
  accelerator: auto
  devices: 1
  num_sanity_val_steps: 0
bootstrap:  # the MBW loop: iterations, flow, shape prior, selection (BootstrapCallback)
  iterations: 2
  epochs_per_iteration: 6
model:
  class_path: mbw.models.detector.KeypointDetector
  init_args:
    backbone: hrnet_tiny_w8
    codec:  # the detector's crop (a multiple of 32) and heatmap sizes (pixels) and target sigma (heatmap pixels)
      input_size: 128
      heatmap_size: 32
      sigma: 1.5
data:
  class_path: mbw.datamodules.DeepLabCutDataModule
  init_args:
    videos: [cam1.mp4, cam2.mp4]
    labels: [cam1.csv, cam2.csv]
