"""The replay itself: bag frames -> :meth:`FramePipeline.push` -> the writer -> the report."""

import dataclasses
import itertools
from pathlib import Path
import shutil
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from tcsfm_ros.core.hybrid import MotionSources
from tcsfm_ros.core.tracker import Tracker
from tcsfm_ros.data.bags import BagReader, BagWriter, FrameError
from tcsfm_ros.pipeline import FAILED, Frame, FramePipeline, NON_FINITE, REJECTED, SKIPPED
from tcsfm_ros.replay.ground_truth import automatic_topic, ground_truth
from tcsfm_ros.replay.previews import DepthPreviews
from tcsfm_ros.replay.results import FrameRecord, ReplayResult, RunInfo, write_results
from tcsfm_ros.replay.settings import (BASE_FRAME, ODOM_FRAME, OUTPUT_FILES, ReplayError,
                                       ReplaySettings, ReplayStopped, resolve_model,
                                       select_device, TOPICS)


class ReplayWriter:
    """The output bag, depth previews and video, written as frames are tracked."""

    def __init__(self, out: Path, settings: ReplaySettings):
        """Open ``out/bag`` and the previews."""
        self.bag = BagWriter(out / 'bag', storage=settings.storage)
        self.depth_previews = DepthPreviews(out, settings.preview_every, settings.video)
        self.tracked = 0

    @property
    def previews(self) -> int:
        """Return the number of depth PNGs written."""
        return self.depth_previews.previews

    def write(self, frame: Frame, frame_id: str, path: Sequence[Tuple[int, np.ndarray]]) -> None:
        """Write what the node publishes for a tracked ``frame`` (stamped as the input).

        ``path``: the pipeline's ``(stamp_ns, odom_T_base)`` path up to and with this frame.
        """
        stamp, pose, estimate = frame.stamp_ns, frame.odom_T_base, frame.estimate
        self.bag.write_odometry(TOPICS['odom'], stamp, ODOM_FRAME, BASE_FRAME, pose,
                                frame.covariance, frame.linear, frame.angular)
        self.bag.write_transform(TOPICS['tf'], stamp, ODOM_FRAME, BASE_FRAME, pose)
        self.bag.write_path(TOPICS['path'], stamp, ODOM_FRAME, list(path))
        self.bag.write_image(TOPICS['depth'], stamp, frame_id, frame.depth)
        self.bag.write_camera_info(TOPICS['depth_info'], stamp, frame_id,
                                   frame.depth_intrinsics)
        self.depth_previews.add(estimate.index, stamp, estimate.depth, frame.image)
        self.tracked += 1

    def close(self) -> None:
        """Finish the bag and the video."""
        self.bag.close()
        self.depth_previews.close()


class _Feed:
    """Bag messages through the pipeline into the writer, one :class:`FrameRecord` each."""

    def __init__(self, pipeline: FramePipeline, writer: ReplayWriter):
        self.pipeline, self.writer = pipeline, writer
        self.records: List[FrameRecord] = []
        self.restarts: List[Dict[str, Any]] = []
        self.wall_ms: List[float] = []
        self.camera_info_rejected: Dict[str, Dict[str, Any]] = {}  # reason -> what it hit

    def message(self, item) -> Optional[FrameError]:
        """Process one item of ``frames_with_errors``; return it if reading must stop."""
        if isinstance(item, FrameError):
            self.records.append(FrameRecord(item.index, item.stamp_ns, 'gap', item.reason))
            return item if item.fatal else None
        tick = time.perf_counter()
        record = FrameRecord(item.index, item.stamp_ns)
        self.records.append(record)
        gap = self._camera(item.camera_info)
        if gap:
            record.status, record.reason = 'gap', gap
            return None
        try:
            decided = self.pipeline.push(record.stamp_ns, item.image, item.encoding,
                                         tag=(record, item.frame_id))
        except Exception as error:  # noqa: B902 - as the node: a bad frame is a gap
            record.status = 'gap'
            record.reason = f'frame at {record.stamp_ns} ns failed: {error}'
            return None
        if self._pushed(record, decided):
            self.wall_ms.append(1e3 * (time.perf_counter() - tick))
        return None

    def _camera(self, info) -> str:
        """Use the frame's CameraInfo (as the node's cache does); return a gap reason or ''.

        A refused CameraInfo is listed (once per reason, with the frames it was the camera of)
        and, as in the node, the previous camera model stays: its frames are tracked with it,
        or are gaps with the reason while there is none yet.
        """
        if info is not None:
            try:
                self.pipeline.set_camera(info.k, info.p, info.d, info.distortion_model,
                                         info.width, info.height, info.r)
            except ValueError as error:
                reason = f'camera_info rejected: {error}'
                record = self.records[-1]
                entry = self.camera_info_rejected.setdefault(reason, {
                    'reason': reason, 'first_index': record.index,
                    'first_stamp_ns': record.stamp_ns, 'frames': 0, 'previous_camera_kept': 0})
                entry['frames'] += 1
                if self.pipeline.camera is None:
                    return reason
                entry['previous_camera_kept'] += 1
        if self.pipeline.camera is None:
            return 'no camera_info at or before this frame'
        return ''

    def _pushed(self, record: FrameRecord, decided: Frame) -> bool:
        """Account for the frame the push decided; return whether it reached the tracker.

        ``decided`` is the pushed frame (``record``'s), or with a centred window the previous
        one, tracked (``record`` then stays pending).
        """
        if decided.status == REJECTED and decided.reason.startswith('image rejected: '):
            record.status, record.reason = 'gap', decided.reason
            return False
        if decided.restarted:
            self.restarts.append({'index': record.index, 'stamp_ns': record.stamp_ns,
                                  'reason': decided.restarted})
        if decided.status == REJECTED:
            record.status, record.reason = 'gap', decided.reason
        elif decided.status == FAILED:
            record.status, record.reason = 'gap', f'frame failed: {decided.reason}'
        elif decided.status == SKIPPED:
            record.reason = decided.reason
        else:
            self.finished(decided)
        return True

    def finished(self, frame: Frame) -> None:
        """Record a tracked or non-finite frame on its own record and write what it published."""
        record, frame_id = frame.tag
        if frame.status == NON_FINITE:
            record.status, record.reason = 'gap', frame.reason
            self.restarts.append({'index': record.index, 'stamp_ns': record.stamp_ns,
                                  'reason': 'non-finite output'})
            return
        estimate = frame.estimate
        record.status, record.reason = 'tracked', ''
        record.odom_T_base = frame.odom_T_base
        record.timings_ms = dict(estimate.timings_ms)
        record.scale, record.scale_source = estimate.scale, estimate.scale_source
        record.quality = estimate.quality
        record.sources = MotionSources(**estimate.source_fields())
        self.writer.write(frame, frame_id, self.pipeline.path)

    def close(self) -> None:
        """Mark frames that never got an estimate (lost in a restart) as gaps."""
        for record in self.records:
            if record.status == 'pending':
                record.status = 'gap'
                record.reason = record.reason or 'no estimate (lost in a tracking restart)'


def _prepare_folder(out: Path, overwrite: bool) -> Path:
    """Create ``out``; refuse (or, with ``overwrite``, remove) an earlier replay's outputs."""
    stale = [out / name.rstrip('/') for name in OUTPUT_FILES if (out / name.rstrip('/')).exists()]
    if stale and not overwrite:
        raise ReplayError(f'{out} already holds replay outputs ({stale[0].name}, ...): choose '
                          'another folder or overwrite')
    for path in stale:
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def replay(bag, out, settings: Optional[ReplaySettings] = None, **options) -> ReplayResult:
    """Replay a bag through the node's pipeline and write trajectories, bag, previews, metrics.

    Args:
        bag: ROS 1 ``.bag``, rosbag2 folder or bare ``.mcap``/``.db3``.
        out: output folder (created; see :data:`~tcsfm_ros.replay.settings.OUTPUT_FILES`).
        settings: a :class:`ReplaySettings` (default: its defaults).
        **options: :class:`ReplaySettings` fields set on top (``model=``, ``gt_topic=`` ...).

    Returns:
        A :class:`ReplayResult`.

    Raises:
        ReplayError: no model, bad arguments, existing outputs.
        ReplayStopped: the bag broke partway; raised after every output was written for the
            messages before the break (``error.result``).
        BagError: the bag or a chosen topic cannot be used (before any frame is processed).
        CheckpointError, ConfigError: the model or an override is unusable.

    """
    settings = dataclasses.replace(settings or ReplaySettings(), **options)
    settings.validate()
    networks, config, model_path = resolve_model(settings)
    device = select_device(settings.device)
    out = _prepare_folder(Path(out), settings.overwrite)
    reader = BagReader(bag)
    try:
        return run(reader, out, settings, Tracker(config, networks, device), model_path)
    finally:
        reader.close()


def run(reader: BagReader, out: Path, settings: ReplaySettings, tracker: Tracker,
        model_path=None) -> ReplayResult:
    """Replay ``reader``'s image topic with ``tracker`` into ``out`` (see :func:`replay`)."""
    stream = reader.frames_with_errors(settings.image_topic, settings.info_topic)
    topic = reader.pick_image_topic(settings.image_topic)
    writer = ReplayWriter(out, settings)
    feed = _Feed(FramePipeline(tracker, 'network', settings.path_max_length), writer)
    started = time.perf_counter()
    try:
        if settings.max_frames:
            stream = itertools.islice(stream, settings.max_frames)
        stopped = _feed_all(reader, stream, topic, feed, settings.progress, started,
                            settings.max_frames)
    finally:
        writer.close()
    wall_s = time.perf_counter() - started
    feed.close()
    truth = _ground_truth(reader, topic, feed.records, settings)
    info = RunInfo(reader.path, topic, tracker.config, tracker.base_T_camera, model_path,
                   tracker.device, feed.restarts, feed.wall_ms, wall_s,
                   dict(writer.bag.counts), writer.previews,
                   extra={'camera_info_rejected': list(feed.camera_info_rejected.values())})
    if stopped is not None:
        info.extra['stopped'] = {'index': stopped.index, 'stamp_ns': stopped.stamp_ns,
                                 'reason': stopped.reason}
    result = write_results(out, feed.records, truth, info)
    if stopped is not None:
        raise ReplayStopped(
            f'{reader.path}: reading stopped at image message {stopped.index} of {topic}: '
            f'{stopped.reason}; the {len(feed.records) - 1} image messages before it were '
            f'replayed ({len(result.tracked)} tracked) and their outputs written to {out}',
            result)
    return result


def _feed_all(reader, stream, topic: str, feed: _Feed, progress: bool,
              started: float, max_frames: int = 0) -> Optional[FrameError]:
    """Feed every message (a progress bar with the rate); return the fatal error, if any."""
    from tqdm import tqdm
    total = reader.message_count(topic)
    if max_frames and total is not None:
        total = min(total, max_frames)
    bar = tqdm(total=total, unit='frame', desc=f'replay {topic}',
               disable=not progress, dynamic_ncols=True)
    try:
        for item in stream:
            stopped = feed.message(item)
            bar.update(1)
            if stopped is not None:
                return stopped
            elapsed = time.perf_counter() - started
            bar.set_postfix(fps=f'{len(feed.wall_ms) / max(elapsed, 1e-9):.1f}',
                            tracked=feed.writer.tracked, refresh=False)
        last = feed.pipeline.finish()
        if last is not None:
            feed.finished(last)
    finally:
        bar.close()
    return None


def _ground_truth(reader: BagReader, topic: str, records: List[FrameRecord],
                  settings: ReplaySettings):
    """Return the ground truth the settings ask for, or the bag's only pose topic's."""
    gt_topic, notes = settings.gt_topic, []
    if settings.wants_automatic_gt:
        gt_topic, notes = automatic_topic(reader, topic, settings.log)
    return ground_truth(reader, records, settings.gt_poses, gt_topic, settings.gt_parent,
                        settings.gt_child, settings.gt_frame, notes)
