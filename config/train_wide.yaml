# The widened synthetic world's model (issue 24): the shipped recipe (config/train_synthetic.yaml,
# same steps, batch, learning rates, losses and model size, so the same CPU budget) on the
# widened world: every sequence draws its own cruising-speed factor, frame rate (the drive keeps
# its m/s, so a lower rate means more metres per frame: ~0.05-4 m per frame overall), camera
# height, pitch, roll and lens from its seed (tcsfm_ros/data/synthetic/mounting.py). 32 shorter
# drives (50 frames) instead of 8 x 200, the same 1,600 frames, so that the ranges are spanned.
#   tcsfm train --config config/train_wide.yaml --out out/train_wide --threads 1
# Training seeds 0-31, validation seed 100; the held-out sets use seeds >= 900
# (config/heldout_synthetic.yaml, config/heldout_wide.yaml, frozen before this was trained).
train:
  steps: 3000
  egomotion_lr: 1.0e-3
  batch_size: 4
  supervised_warmup_steps: 600
  supervised_warmup_weight: 1.0
  supervised_warmup_pose_weight: 1.0
  log_every: 10
  image_every: 250
  val_every: 250
  checkpoint_every: 250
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
