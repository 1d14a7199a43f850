# The paper's KITTI odometry training (DESIGN.md §1): 192x640, ResNet18 (width 64), 4-pass
# feedback-coupled egomotion, paper loss, Adam (0.9, 0.999), lr 1e-4 depth / 2e-4 egomotion
# halved four times, 20 epochs, sequences 00, 02, 05-08 for training and 09 for validation.
# A delta on the defaults; set the dataset root on the command line:
#   tcsfm train --config config/train_kitti.yaml --out out/train_kitti data.root=/data/kitti_odometry
#   torchrun --nproc_per_node 4 -m tcsfm_ros.cli.train --config config/train_kitti.yaml ...
# Not reproduced here: the Oxford RobotCar pre-training the paper starts from (pass such a
# checkpoint as train.init_checkpoint); the paper's batch size is not stated (ours: 4/process).
train:
  epochs: 20
  batch_size: 4
  depth_lr: 1.0e-4
  egomotion_lr: 2.0e-4
  betas: [0.9, 0.999]
  lr_halvings: 4
  val_every: 2000
  checkpoint_every: 2000
  image_every: 500
data:
  source: kitti_odometry
  camera: 2
  train_sequences: ['00', '02', '05', '06', '07', '08']
  val_sequences: ['09']
  window: 3
  stride: 1
  num_workers: 4
model:
  image_height: 192
  image_width: 640
  encoder_width: 64
egomotion:
  iterations: 4
loss:
  preset: paper
