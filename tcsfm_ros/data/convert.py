"""Convert any :class:`~tcsfm_ros.data.frames.FrameSource` into a ROS 2 bag.

The bag holds ``sensor_msgs/Image`` (rgb8, or mono8 for grey sources) and ``CameraInfo`` on
:data:`IMAGE_TOPIC` / :data:`INFO_TOPIC` in the optical frame :data:`CAMERA_FRAME`, the
ground-truth camera pose (``geometry_msgs/PoseStamped`` of the camera's optical frame in
:data:`WORLD_FRAME`) on :data:`GT_TOPIC` when the source has poses, and ``/clock``.
"""

from typing import Callable, Iterator, Optional

from tcsfm_ros.data.bags import CameraFrame, PoseSample, write_bag
from tcsfm_ros.data.frames import DatasetFrame, FrameSource

IMAGE_TOPIC = '/camera/image_raw'
INFO_TOPIC = '/camera/camera_info'
GT_TOPIC = '/ground_truth/pose'
CAMERA_FRAME = 'camera_optical_frame'
WORLD_FRAME = 'world'


def camera_frame(index: int, frame: DatasetFrame) -> CameraFrame:
    """Return the bag writer's view of a dataset frame (grey stays one channel)."""
    image = frame.image[..., 0] if frame.was_mono else frame.image
    return CameraFrame(index, frame.stamp_ns, image, 'mono8' if frame.was_mono else 'rgb8',
                       CAMERA_FRAME, frame.intrinsics)


def source_to_bag(source: FrameSource, out, storage: str = 'mcap',
                  progress: Optional[Callable[[int], None]] = None) -> int:
    """Write every frame of ``source`` (and its poses) to the new bag folder ``out``.

    The bag writer interleaves ground truth by stamp and so needs the poses first: a source
    with poses is read twice (once for the poses, once for the images). ``progress`` is called
    with the index of each frame written. Returns the frame count.
    """
    poses = []
    if source.has_poses:
        for index in range(len(source)):
            frame = source.frame(index)
            if frame.world_T_camera is not None:
                poses.append(PoseSample(frame.stamp_ns, frame.world_T_camera, WORLD_FRAME,
                                        CAMERA_FRAME))

    def frames() -> Iterator[CameraFrame]:
        for index in range(len(source)):
            yield camera_frame(index, source.frame(index))
            if progress is not None:
                progress(index)

    return write_bag(out, frames(), poses, image_topic=IMAGE_TOPIC, info_topic=INFO_TOPIC,
                     gt_topic=GT_TOPIC, frame_id=CAMERA_FRAME, storage=storage)
