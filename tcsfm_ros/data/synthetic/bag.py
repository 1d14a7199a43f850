"""Stream a synthetic sequence into a rosbag2 through :func:`tcsfm_ros.data.bags.write_bag`.

The bag holds ``sensor_msgs/Image`` (rgb8) and ``CameraInfo`` (pinhole, D = 0, P = [K | 0])
per frame, the ground-truth ``world_T_camera`` of every frame (``geometry_msgs/PoseStamped``,
parent ``world`` = the first camera's optical frame, child the camera's optical frame) and
``/clock``. Depth and the moving-object mask have no place in it (write the KITTI layout for
those).
"""

from pathlib import Path
from typing import Callable, Iterator, List, Optional, Union

from tcsfm_ros.data.synthetic.sequence import SyntheticFrame, SyntheticSequence

CAMERA_FRAME_ID = 'camera_optical_frame'
WORLD_FRAME_ID = 'world'


def camera_frames(sequence: SyntheticSequence,
                  progress: Optional[Callable[[SyntheticFrame], None]] = None) -> Iterator:
    """Render and yield the frames as ``tcsfm_ros.data.bags.CameraFrame`` (streaming)."""
    from tcsfm_ros.data.bags import CameraFrame
    for frame in sequence:
        yield CameraFrame(index=frame.index, stamp_ns=_nanoseconds(frame.stamp),
                          image=frame.image, encoding='rgb8', frame_id=CAMERA_FRAME_ID,
                          intrinsics=frame.intrinsics)
        if progress is not None:
            progress(frame)


def pose_samples(sequence: SyntheticSequence) -> List:
    """Return the ground truth as ``tcsfm_ros.data.bags.PoseSample`` s (no rendering)."""
    from tcsfm_ros.data.bags import PoseSample
    return [PoseSample(_nanoseconds(stamp), pose.copy(), WORLD_FRAME_ID, CAMERA_FRAME_ID)
            for stamp, pose in zip(sequence.stamps, sequence.world_T_camera)]


def write_synthetic_bag(sequence: SyntheticSequence, path: Union[str, Path],
                        progress: Optional[Callable[[SyntheticFrame], None]] = None,
                        storage: str = 'mcap') -> int:
    """Render ``sequence`` into a new rosbag2 folder ``path``; return the frames written."""
    from tcsfm_ros.data.bags import write_bag
    return write_bag(path, camera_frames(sequence, progress), pose_samples(sequence),
                     frame_id=CAMERA_FRAME_ID, storage=storage)


def _nanoseconds(stamp_s: float) -> int:
    """Return a stamp in seconds as integer nanoseconds."""
    return int(round(stamp_s * 1e9))
