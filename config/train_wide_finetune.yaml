# The widened world's model as trained here (issue 24): config/train_wide.yaml (the shipped
# recipe on the widened world), started from the shipped model's weights instead of random
# ones, for 900 steps (the from-scratch 3,000-step run did not fit the shared 2-core CPU
# before the session's deadline: five agents on two cores gave it ~0.15 steps/s). A short
# supervised warm-up (150 steps) adapts the egomotion outputs to the new motion range
# (up to ~4 m per frame) before the self-supervised terms take over; the learning rates are
# halved 4 times over the 900 steps, as over the recipe's 3,000.
#   tcsfm train --config config/train_wide_finetune.yaml --out out/train_wide_ft --threads 1
train:
  steps: 900
  init_checkpoint: models/tcsfm_synthetic.pt
  egomotion_lr: 1.0e-3
  batch_size: 4
  supervised_warmup_steps: 150
  supervised_warmup_weight: 1.0
  supervised_warmup_pose_weight: 1.0
  log_every: 10
  image_every: 150
  val_every: 150
  checkpoint_every: 150
data:
  source: synthetic
  train_sequences: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21,
                    22, 23, 24, 25, 26, 27, 28, 29, 30, 31]
  val_sequences: [100]
  frames: 50
  moving_objects: 2
  speed_factor: [0.15, 1.5]     # log-uniform, on the cruising speed (0.3-1.5 m/frame at 10 Hz)
  frame_rate_hz: [2.5, 10.0]    # log-uniform; 2.5 Hz = 4x the metres per frame of 10 Hz
  camera_height_m: [0.3, 2.5]
  pitch_deg: [-15.0, 5.0]       # negative: looking down
  roll_deg: [-3.0, 3.0]
  hfov_deg: [50.0, 110.0]       # horizontal field of view; intrinsics follow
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
  supervised_pose_weight: 0.1
  supervised_pose_norm: l2
