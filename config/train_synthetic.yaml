# The shipped demo model: trained on CPU on the procedural synthetic driving world.
# A delta on the defaults (tcsfm_ros/training/config.py, tcsfm_ros/core/config.py).
# Narrow encoder at 64x192, 4-pass feedback-coupled egomotion, the paper loss, plus a
# supervised warm-up on the synthetic world's exact depth and motion and down-weighted
# supervised terms kept through training; everything else is self-supervised. The supervised
# pose term is squared (l2): with l1, every sample pulls with the same force, and on mostly
# straight driving the rotation outputs never left their initial values (MODEL_CARD.md).
# The egomotion learning rate is 5x the paper's 2e-4: in 3,000 steps from a fresh network the
# paper's rate left the 1-pass ablation's rotation outputs near their initial size (yaw-rate
# gain 0.011), so the ablation measured a saddle instead of the feedback coupling.
#   tcsfm train --config config/train_synthetic.yaml --out out/train_synthetic --threads 1
# The 1-iteration ablation model: the same with egomotion.iterations=1 (same steps).
# Training seeds 0-7; the held-out set (config/heldout_synthetic.yaml) uses seeds >= 900.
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
  train_sequences: [0, 1, 2, 3, 4, 5, 6, 7]
  val_sequences: [100]
  frames: 200
  moving_objects: 2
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
