# Train, or fine-tune, on the robot's own recording: a ROS 1 / ROS 2 bag (MCAP or sqlite3),
# self-supervised (no labels). A delta on the defaults (tcsfm_ros/training/config.py,
# tcsfm_ros/core/config.py); the bag is set on the command line:
#   tcsfm train --config config/train_bag.yaml --out out/train_bag data.root=RECORDING.mcap
# The frames are those vo_node would track (docs/training.md#training-on-a-bag): the image
# topic (data.image_topic, default the bag's only one) with its CameraInfo (undistorted as the
# node does), input.stride and input.crop as the node applies them, split into segments where
# the node would restart tracking (a stamp gap over input.max_gap_s, a stamp going back, a
# camera change) and around every frame that cannot be used; no window crosses a segment.
# Several bags: data.root=FOLDER data.train_sequences=[a.mcap,b.bag]; a validation bag:
# data.val_sequences=[c.mcap]; here the last 20 % of the frames are held back instead.
# Fine-tunes the shipped model (its model section below must match it). From the authors'
# best_model.pt: train.init_checkpoint=best_model.pt train.init_preset=authors_kitti with the
# preset's model section (docs/authors.md). From scratch: train.init_checkpoint=null.
train:
  steps: 1000
  batch_size: 4
  depth_lr: 5.0e-5
  egomotion_lr: 1.0e-4
  lr_halvings: 2
  log_every: 10
  image_every: 100
  val_every: 100
  checkpoint_every: 100
  init_checkpoint: models/tcsfm_synthetic.pt
data:
  source: bag
  train_sequences: ['.']
  val_sequences: []
  val_fraction: 0.2
  window: 3
  stride: 1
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
