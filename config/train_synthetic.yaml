# The shipped demo model: trained on CPU on the procedural synthetic driving world.
# A delta on the defaults (tcsfm_ros/training/config.py, tcsfm_ros/core/config.py).
# Narrow encoder at 64x192, 4-pass feedback-coupled egomotion, the paper loss, plus a short
# supervised depth warm-up and a down-weighted supervised term kept through training (the
# synthetic world has exact depth); everything else is self-supervised.
#   tcsfm train --config config/train_synthetic.yaml --out out/train_synthetic
train:
  steps: 3000
  batch_size: 4
  supervised_warmup_steps: 300
  supervised_warmup_weight: 1.0
  log_every: 10
  image_every: 250
  val_every: 250
  checkpoint_every: 250
data:
  source: synthetic
  train_sequences: [0, 1, 2, 3, 4, 5]
  val_sequences: [100]
  frames: 100
  num_workers: 0
model:
  image_height: 64
  image_width: 192
  encoder_width: 16
  egomotion_channels: [16, 16, 32, 32, 64, 64, 64]
egomotion:
  iterations: 4
loss:
  preset: paper
  supervised_depth_weight: 0.05
