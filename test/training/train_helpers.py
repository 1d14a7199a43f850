"""Tiny training configs on the real KITTI 06 excerpt (shared data), for the trainer tests."""

from pathlib import Path
import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'core'))

from reference import shared_dir  # noqa: E402

from tcsfm_ros.training.config import TrainingConfig  # noqa: E402


def kitti_root() -> str:
    """Return the KITTI odometry excerpt root (sequences 01 and 06, 51 gray frames each)."""
    return str(shared_dir() / 'data' / 'kitti_odometry')


def tiny_config(**overrides) -> TrainingConfig:
    """Return a 64x192, width-8 encoder, 2-pass config on a few frames of KITTI 06 / 01."""
    base = {
        'train': {'steps': 6, 'batch_size': 2, 'log_every': 1, 'image_every': 0,
                  'val_every': 3, 'checkpoint_every': 3, 'tensorboard': False,
                  'deterministic': True},
        'data': {'source': 'kitti_odometry', 'root': kitti_root(), 'camera': 0,
                 'train_sequences': ['06'], 'val_sequences': ['01'], 'max_frames': 8,
                 'num_workers': 0},
        'model': {'image_height': 64, 'image_width': 192, 'encoder_width': 8,
                  'egomotion_channels': [8, 8, 16, 16, 32, 32, 32]},
        'egomotion': {'iterations': 2},
    }
    config = TrainingConfig.from_dict(base)
    return config.with_overrides(overrides) if overrides else config
