"""The demo's outputs: the recorded bag, the per-frame records, the metrics and the report.

The same files as ``tcsfm replay`` (:func:`tcsfm_ros.replay.write_results`), from what
the node published over DDS (:class:`~tcsfm_ros.demo.drive.DemoRun`).
"""

import os
from pathlib import Path
import time
from typing import Any, Dict, List, Tuple

import numpy as np

from tcsfm_ros.data.bags import pose_msg_to_matrix
from tcsfm_ros.data.bags.messages import stamp_ns
from tcsfm_ros.demo.drive import base_T_camera, DEMO_FILES, DemoRun, RECORDED
from tcsfm_ros.replay import (DepthPreviews, FrameRecord, GroundTruth, ReplayResult, RunInfo,
                              TOPICS, write_results)


def _write_bag(run: DemoRun, live) -> Tuple[Dict[int, Any], Dict[int, Any], Dict[str, int]]:
    """Write ``bag/``: the input as played and the node's messages as received, plus ``/tf``.

    Returns the decoded Odometry and depth Image messages by stamp and the bag's counts.
    """
    from rosbags.highlevel import AnyReader
    from tcsfm_ros.data.bags import BagWriter

    writer = BagWriter(run.out / 'bag')
    decoded = []
    for message in live.messages:
        msg = writer.store.deserialize_cdr(message.data, message.msgtype)
        decoded.append((stamp_ns(msg.header.stamp), message, msg))
    order = {topic: number for number, topic in enumerate(RECORDED)}
    decoded.sort(key=lambda item: (item[0], order[item[1].topic]))
    odometry: Dict[int, Any] = {}
    depths: Dict[int, Any] = {}
    try:
        with AnyReader([Path(run.input_bag)]) as reader:  # the input as played, for viewers
            for connection, stamp, data in reader.messages():
                if connection.topic != '/clock':
                    writer.write_serialized(connection.topic, connection.msgtype, data, stamp)
        for stamp, message, msg in decoded:
            writer.write_serialized(message.topic, message.msgtype, message.data, stamp)
            if message.topic == TOPICS['odom']:
                odometry[stamp] = msg
                # What the node's TF broadcaster sends with every pose (needs tf2_ros).
                writer.write_transform(TOPICS['tf'], stamp, msg.header.frame_id,
                                       msg.child_frame_id, pose_msg_to_matrix(msg.pose.pose))
            elif message.topic == TOPICS['depth']:
                depths[stamp] = msg
    finally:
        writer.close()
    return odometry, depths, dict(writer.counts)


def _records(run: DemoRun, odometry, depths, previews: DepthPreviews) -> List[FrameRecord]:
    """Return one record per rendered frame (tracked where an ``/odom`` came back)."""
    records: List[FrameRecord] = []
    for index, stamp_s in enumerate(run.sequence.stamps):
        stamp = int(round(stamp_s * 1e9))
        record = FrameRecord(index, stamp)
        msg = odometry.get(stamp)
        if msg is None:
            record.status, record.reason = 'gap', f'no {TOPICS["odom"]} received for this frame'
        else:
            record.status, record.odom_T_base = 'tracked', pose_msg_to_matrix(msg.pose.pose)
            record.scale_source = 'not published'
        records.append(record)
        depth = depths.get(stamp)
        if depth is not None and msg is not None:
            values = np.frombuffer(bytes(depth.data), np.float32).reshape(depth.height,
                                                                          depth.width)
            previews.add(index, stamp, values, run.images.get(index))
    previews.close()
    return records


def _demo_metrics(run: DemoRun, live, odometry) -> Dict[str, Any]:
    """Return the ``demo`` section of ``metrics.json``: what was sent, received, recorded."""
    index_of = {int(round(stamp * 1e9)): i for i, stamp in enumerate(run.sequence.stamps)}
    return {
        'what': 'a rendered synthetic drive played into vo_node over ROS 2 (DDS), its outputs '
                'recorded as received',
        'seed': run.sequence.seed,
        'rendered': {'frames': len(run.sequence), 'width': run.sequence.config.width,
                     'height': run.sequence.config.height},
        'rate': run.rate,
        'frames_sent': live.play.published.get(run.image_topic, 0),
        'node_command': run.command, 'node_returncode': run.returncode,
        'node_diagnostics': live.diagnostics,
        'recorded': {topic: live.count(topic) for topic in RECORDED},
        'stopped_because': live.stopped_because,
        'odom_for_unknown_stamps': len(sorted(set(odometry) - set(index_of))),
        'ros_domain_id': os.environ.get('ROS_DOMAIN_ID', '0 (unset)'),
        'rmw_implementation': os.environ.get('RMW_IMPLEMENTATION', '(default)'),
        'phases_s': run.timings,
        'frame_wall_ms': 'interval between successive /odom arrivals at the recorder; wall_s '
                         'runs from the start of playback to the last /odom',
    }


def write_outputs(run: DemoRun, live, preview_every: int, video: bool) -> ReplayResult:
    """Decode the recording, write the output bag, previews, trajectories and report."""
    tick = time.monotonic()
    odometry, depths, counts = _write_bag(run, live)
    previews = DepthPreviews(run.out, preview_every, video)
    records = _records(run, odometry, depths, previews)
    arrivals = sorted(m.received_s for m in live.messages if m.topic == TOPICS['odom'])
    run.timings['write_s'] = time.monotonic() - tick
    run.timings['total_s'] = time.monotonic() - run.started
    demo = _demo_metrics(run, live, odometry)
    truth = GroundTruth(list(run.sequence.world_T_camera),
                        f'synthetic sequence seed {demo["seed"]} (the exact world_T_camera of '
                        'the rendered camera; row i = frame i)', 'camera')
    info = RunInfo(run.input_bag, run.image_topic, run.config, base_T_camera(run.config),
                   run.model_path, live.diagnostics.get('device', 'unknown'), [],
                   list(1e3 * np.diff([live.play_started_s] + arrivals)),
                   (arrivals[-1] - live.play_started_s) if arrivals else 0.0, counts,
                   previews.previews,
                   title='tcsfm demo: a synthetic drive through vo_node over ROS 2',
                   extra={'demo': demo})
    result = write_results(run.out, records, truth, info)
    _append_report(run.out, demo, live)
    return result


def _append_report(out: Path, demo: Dict[str, Any], live) -> None:
    """Add the live run's own section to ``report.md``."""
    diagnostics = demo['node_diagnostics']
    lines = [
        '', '## The live run', '',
        f'`vo_node` ran as its own process (`{" ".join(demo["node_command"][1:])}`, exit '
        f'status {demo["node_returncode"]}); the rendered bag was played into it over DDS '
        f'(ROS_DOMAIN_ID {demo["ros_domain_id"]}, {demo["rmw_implementation"]}) and its '
        'outputs recorded as received.', '',
        '| | frames |', '|---|---|',
        f'| images played | {demo["frames_sent"]} |',
        f'| received by the node | {diagnostics.get("received", "n/a")} |',
        f'| processed (published) by the node | {diagnostics.get("processed", "n/a")} |',
        f'| dropped / rejected / failed | {diagnostics.get("dropped", "n/a")} / '
        f'{diagnostics.get("rejected", "n/a")} / {diagnostics.get("failed", "n/a")} |',
        f'| `/odom` recorded | {demo["recorded"].get(TOPICS["odom"], 0)} |', '',
        f'Recording stopped: {demo["stopped_because"]}. Node restarts: '
        f'{diagnostics.get("restarts", "n/a")}; median latency '
        f'{diagnostics.get("latency_ms_median", "n/a")} ms. Phases (s): '
        + ', '.join(f'{k} {v:.1f}' for k, v in demo['phases_s'].items()) + '.', '',
        'Frame timings above are the intervals between `/odom` arrivals (the node runs at '
        'the playback rate or its own speed, whichever is slower). The node publishes no '
        'per-stage timings or scale source; `tcsfm replay` on `input_bag/` gives them.', '']
    lines += [f'* `{name}`: {what}' for name, what in DEMO_FILES.items()]
    lines += ["* `bag/`: the input topics as played plus the node's `/odom`, `/path`, "
              '`/depth/image`, `/depth/camera_info` as received, and `/tf` (odom -> '
              'base_link) from each `/odom`; view it with `rviz2 -d config/vo.rviz` while '
              '`ros2 bag play out/demo/bag`, or open the MCAP in Foxglove.', '']
    with open(out / 'report.md', 'a', encoding='utf-8') as handle:
        handle.write('\n'.join(lines))
