"""vo_node's start-up: seconds from the process's start to its first Odometry over DDS (issue 32).

``python benchmarks/startup.py [--trials 3] [--name startup]`` runs, for each trial and each
model, ``vo_node`` three times as a robot starts it (``python -m tcsfm_ros.ros.vo_node_main
--ros-args -p model_path:=...``, ``inference.backend`` its default ``auto``): with the backend
cache off (``inference.cache_dir:=none``: every start exports and compiles, as before the cache),
cold (an empty cache folder: export, compile and write) and warm (the same folder again). The
models: the shipped one (``models/tcsfm_synthetic.pt``, 64x192) and a 192x640 checkpoint, the
authors' ``best_model.pt`` format with the fill-B weights of the conformance references
(``--layout``: ``shared/reference/tcsfm_checkpoint_layout.json``; ``model_preset:=authors_kitti``)
or, without that file, our format with random weights at the default 192x640 architecture.

Each run is one loopback-only network namespace (``unshare -rn``, ``lo`` up, ``ROS_DOMAIN_ID``
71, Fast DDS) holding a camera process (this script with ``--inner``: rgb8 613x185 images with
their CameraInfo at 10 Hz from before the node starts, as a running camera) that starts the node
and times, with the monotonic clock, from just before the node's ``Popen`` to the first Odometry
whose bytes reach its subscription. The node's ``start-up:`` log lines (the phases: imports,
model load, backends with what the cache found, first Odometry) are kept. Writes
``benchmarks/NAME.json`` and ``benchmarks/NAME.md``.
"""

import argparse
import json
import os
from pathlib import Path
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Optional

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / 'models' / 'tcsfm_synthetic.pt'
LAYOUT = REPO.parent / 'shared' / 'reference' / 'tcsfm_checkpoint_layout.json'
DOMAIN_ID = 71
CAMERA_HZ = 10.0
#: The goals of issue 32: the first Odometry with a warm cache, seconds after the process starts.
GOALS_S = {'shipped 64x192': 3.0, '192x640': 5.0}
CONDITIONS = ('off', 'cold', 'warm')
#: Fast DDS reads a participant's profile from the file this variable names.
PROFILE_VARIABLE = 'FASTDDS_DEFAULT_PROFILES_FILE'


def inner(spec_path: str) -> int:
    """Camera + recorder inside the namespace: start vo_node, time its first Odometry."""
    import rclpy
    from rclpy.event_handler import PublisherEventCallbacks
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CameraInfo, Image

    from tcsfm_ros.bench.timing import texture_frames
    from tcsfm_ros.ros.bench_node import camera_messages
    from tcsfm_ros.bench.node import node_camera, NODE_IMAGE_SIZE
    from tcsfm_ros.ros.spinning import Spinner
    spec = json.loads(Path(spec_path).read_text())
    reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('startup_camera', context=context)
    first = {}
    arrived = threading.Event()

    def on_matched(info):  # the node's image subscription discovered (DDS)
        if info.current_count > 0:
            first.setdefault('matched', time.monotonic())
    image_pub = node.create_publisher(Image, 'image', reliable, event_callbacks=(
        PublisherEventCallbacks(matched=on_matched)))
    info_pub = node.create_publisher(CameraInfo, 'camera_info', reliable)

    def on_odometry(serialized):  # raw: timed when its bytes arrive
        first.setdefault('t', time.monotonic())
        arrived.set()
    node.create_subscription(Odometry, 'odom', on_odometry, reliable, raw=True)
    spinner = Spinner(context, [node]).start()
    height, width, camera = node_camera({'image_size': list(NODE_IMAGE_SIZE)})
    frames = texture_frames(16, (height, width))
    stop = threading.Event()
    published = [0]

    def run_camera():  # a camera that runs before, during and after the node's start
        start = time.monotonic()
        while not stop.is_set():
            image, info = camera_messages(frames[published[0] % len(frames)], time.time_ns(),
                                          camera)
            info_pub.publish(info)
            image_pub.publish(image)
            published[0] += 1
            stop.wait(max(0.0, start + published[0] / CAMERA_HZ - time.monotonic()))
    camera_thread = threading.Thread(target=run_camera, daemon=True)
    camera_thread.start()
    # A robot's camera driver has usually run for a while when the node (re)starts; a camera
    # started with the node is the other case (lead 0): DDS discovery differs between them.
    stop.wait(spec.get('camera_lead_s', 0.0))
    log_path = Path(spec['log'])
    command = [sys.executable, '-m', 'tcsfm_ros.ros.vo_node_main', '--ros-args',
               '-p', f'model_path:={spec["model"]}', '-p', 'device:=cpu',
               '-p', f'inference.cache_dir:={spec["cache_dir"]}']
    if spec.get('preset'):
        command += ['-p', f'model_preset:={spec["preset"]}']
    env = dict(os.environ, RCUTILS_LOGGING_BUFFERED_STREAM='0', PYTHONUNBUFFERED='1')
    env.pop(PROFILE_VARIABLE, None)  # the camera's DDS profile is the camera's alone
    with open(log_path, 'w') as log:
        started = time.monotonic()
        child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env,
                                 cwd=str(REPO))
        threading.Thread(target=lambda: (child.wait(), arrived.set()), daemon=True).start()
        arrived.wait(spec['timeout_s'])  # the first Odometry, or the node's exit
        first_s = first['t'] - started if 't' in first else None
        matched_s = first['matched'] - started if 'matched' in first else None
        time.sleep(0.3)  # let the node write its first-Odometry line
        child.send_signal(signal.SIGINT)
        try:
            child.wait(30)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    stop.set()
    camera_thread.join()
    Path(spec['out']).write_text(json.dumps({'first_odometry_s': first_s,
                                             'image_subscription_matched_s': matched_s,
                                             'camera_frames': published[0],
                                             'returncode': child.returncode}))
    spinner.stop()
    node.destroy_node()
    rclpy.shutdown(context=context)
    return 0


PHASE = re.compile(r'start-up: (interpreter and imports|model load|backends) ([0-9.]+) s')
SINCE = re.compile(r'start-up: first Odometry published, its frame tracked in ([0-9.]+) s '
                   r'\(([0-9.]+) s since the process started\)')


def phases(log: str) -> dict:
    """Return the seconds of the node's start-up lines in its log, and its backends line."""
    out = {}
    for line in log.splitlines():
        found = PHASE.search(line)
        if found:
            out[found.group(1)] = float(found.group(2))
            if found.group(1) == 'backends':
                out['backends_line'] = line.split('start-up: backends ', 1)[1]
                ready = re.search(r'\(([0-9.]+) s since the process started\)', line)
                if ready:
                    out['backends ready (node clock)'] = float(ready.group(1))
        found = SINCE.search(line)
        if found:
            out['first frame tracked'] = float(found.group(1))
            out['first Odometry (node clock)'] = float(found.group(2))
    return out


def camera_profile(folder: Path, announce_s: float) -> Path:
    """Write the camera's Fast DDS profile: it announces its participant every ``announce_s``."""
    seconds, fraction = divmod(announce_s, 1.0)
    path = folder / f'camera_fastdds_{announce_s:g}.xml'
    path.write_text(
        '<?xml version="1.0" encoding="UTF-8" ?>\n<dds xmlns="http://www.eprosima.com">'
        '<profiles><participant profile_name="camera" is_default_profile="true"><rtps>'
        '<builtin><discovery_config><leaseAnnouncement>'
        f'<sec>{int(seconds)}</sec><nanosec>{int(round(fraction * 1e9))}</nanosec>'
        '</leaseAnnouncement></discovery_config></builtin></rtps></participant></profiles>'
        '</dds>\n')
    return path


def run_once(model: dict, cache_dir: str, folder: Path, timeout_s: float,
             profile: Optional[Path] = None, camera_lead_s: float = 0.0) -> dict:
    """Start vo_node once in a fresh loopback namespace; return its timings.

    ``profile``: the camera's Fast DDS profile (None: Fast DDS's defaults, as the node's);
    ``camera_lead_s``: how long the camera publishes before the node's process starts.
    """
    spec = {'model': model['path'], 'preset': model.get('preset'), 'cache_dir': cache_dir,
            'timeout_s': timeout_s, 'camera_lead_s': camera_lead_s,
            'log': str(folder / 'node.log'),
            'out': str(folder / 'result.json')}
    spec_path = folder / 'spec.json'
    spec_path.write_text(json.dumps(spec))
    camera = f'{PROFILE_VARIABLE}={profile} ' if profile else ''
    shell = (f'ip link set lo up && {camera}ROS_DOMAIN_ID={DOMAIN_ID} '
             f'RMW_IMPLEMENTATION=rmw_fastrtps_cpp '
             f'{sys.executable} {Path(__file__).resolve()} --inner {spec_path}')
    child = subprocess.run(['unshare', '-rn', 'sh', '-c', shell], capture_output=True,
                           text=True, timeout=timeout_s + camera_lead_s + 120, cwd=str(REPO))
    if not Path(spec['out']).exists():
        raise RuntimeError(f'startup run failed ({child.returncode}): {child.stderr[-3000:]}')
    result = json.loads(Path(spec['out']).read_text())
    log = Path(spec['log']).read_text()
    result.update(phases(log))
    if result['first_odometry_s'] is None:
        result['log_tail'] = log[-3000:]
    return result


def _cpu_model() -> str:
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as stream:
            return next((line.split(':', 1)[1].strip() for line in stream
                         if line.startswith('model name')), '')
    except OSError:
        return ''


def make_models(folder: Path, layout: Path) -> list:
    """Return the models: the shipped one and a 192x640 checkpoint written into ``folder``."""
    models = [{'label': 'shipped 64x192', 'path': str(SHIPPED)}]
    if layout.exists():
        from tcsfm_ros.evaluation.reference_weights import write_authors_checkpoint
        path = write_authors_checkpoint(json.loads(layout.read_text()),
                                        folder / 'best_model.pt')
        models.append({'label': '192x640', 'path': str(path), 'preset': 'authors_kitti',
                       'what': "the authors' best_model.pt format, fill-B weights, "
                               'model_preset authors_kitti'})
    else:
        import torch

        from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
        from tcsfm_ros.core.config import Config
        torch.manual_seed(0)
        config = Config()
        path = folder / 'random_192x640.pt'
        save_checkpoint(path, config, *build_networks(config.model))
        models.append({'label': '192x640', 'path': str(path),
                       'what': 'our format, random weights, the default 192x640 architecture'})
    models[0]['what'] = 'the shipped model (models/tcsfm_synthetic.pt), its own config'
    return models


PHASES = ('interpreter and imports', 'model load', 'backends', 'backends ready (node clock)',
          'image_subscription_matched_s', 'first frame tracked')
#: A start whose image subscription was matched this long after the node had it is counted
#: as one that waited for Fast DDS's discovery resend (about 3 s after a participant starts).
DDS_WAIT_S = 1.0


def _dds_wait(run) -> bool:
    matched, ready = run.get('image_subscription_matched_s'), run.get(
        'backends ready (node clock)')
    return matched is not None and ready is not None and matched - ready > DDS_WAIT_S


def summarise(runs: list) -> dict:
    """Return per DDS variant, model and condition the first-Odometry seconds and phases."""
    table = {}
    for run in runs:
        table.setdefault(run['dds'], {}).setdefault(run['model'], {}).setdefault(
            run['condition'], []).append(run)
    out = {}
    for dds, models in table.items():
        for model, conditions in models.items():
            for condition, items in conditions.items():
                out.setdefault(dds, {}).setdefault(model, {})[condition] = _row(items)
    return out


def _row(items: list) -> dict:
    values = [r['first_odometry_s'] for r in items if r['first_odometry_s'] is not None]
    row = {'n': len(items), 'odometry': len(values), 'dds_waits': sum(map(_dds_wait, items))}
    if values:
        row.update(median_s=statistics.median(values), min_s=min(values), max_s=max(values))
        unaffected = [r['first_odometry_s'] for r in items
                      if r['first_odometry_s'] is not None and not _dds_wait(r)]
        if unaffected:
            row['max_without_dds_wait_s'] = max(unaffected)
    for phase in PHASES:
        got = [r[phase] for r in items if r.get(phase) is not None]
        if got:
            row[f'{phase} median_s'] = statistics.median(got)
    return row


def _goal(model: str, row: dict) -> str:
    limit = GOALS_S[model]
    if 'median_s' not in row or row['odometry'] < row['n']:
        return f'<= {limit:g} s: missed (no Odometry in {row["n"] - row["odometry"]} starts)'
    verdict = 'met' if row['max_s'] <= limit else (
        'median met, worst missed' if row['median_s'] <= limit else 'missed')
    text = f'<= {limit:g} s: {verdict} (worst {row["max_s"]:.2f}'
    if row['dds_waits'] and 'max_without_dds_wait_s' in row:
        text += f'; {row["max_without_dds_wait_s"]:.2f} without the DDS wait'
    return text + ')'


def _dds_label(announce_s: float, camera_lead_s: float = 0.0) -> str:
    if not announce_s:
        label = 'Fast DDS defaults (participants announce every 3 s)'
    else:
        label = f'the camera announces its participant every {announce_s:g} s'
    if camera_lead_s:
        return f'{label}, the camera running {camera_lead_s:g} s before the node starts'
    return label


def render(results: dict) -> str:
    """Return the markdown report of ``results``."""
    lines = ['# vo_node start-up: process start to the first Odometry (issue 32)', '',
             f'Command: `{results["command"]}` ({results["wall_s"]:.0f} s). Machine: '
             f'{results["cpus"]} CPUs ({results.get("cpu", "")}); load average at the start '
             f'{"/".join(f"{v:.2f}" for v in results["load_start"])}, at the end '
             f'{"/".join(f"{v:.2f}" for v in results["load_end"])}.', '',
             'Each start: `python -m tcsfm_ros.ros.vo_node_main` with the model, `device:=cpu`, '
             '`inference.backend` auto (openvino here) and `inference.cache_dir` `none` (off: '
             'as before the cache) / a fresh folder (cold) / that folder again (warm), in a '
             'loopback-only namespace (`unshare -rn`, `lo` up, Fast DDS) with a camera '
             f'publishing rgb8 613x185 at {CAMERA_HZ:g} Hz from before the node starts; the '
             "time is from just before the node's Popen to the first Odometry received. The "
             "node always runs Fast DDS's defaults; the camera runs them too or announces its "
             'participant more often (a Fast DDS profile of the camera process alone, '
             "`leaseAnnouncement`), as each table's title says."]
    for dds, models in results['summary'].items():
        lines += ['', f'## {dds}', '',
                  '| model | cache | first Odometry s: median (min-max) | imports | model load '
                  '| backends | node ready | image sub. matched | first frame | DDS waits '
                  '| goal |', '|---|---|---|---|---|---|---|---|---|---|---|']
        for model, conditions in models.items():
            for condition in CONDITIONS:
                row = conditions.get(condition)
                if row is None:
                    continue
                first = (f'{row["median_s"]:.2f} ({row["min_s"]:.2f}-{row["max_s"]:.2f})'
                         if 'median_s' in row else 'none')
                cells = [f'{row[f"{p} median_s"]:.2f}' if f'{p} median_s' in row else '-'
                         for p in PHASES]
                goal = _goal(model, row) if condition == 'warm' else ''
                lines.append(f'| {model} | {condition} | {first} | {" | ".join(cells)} | '
                             f'{row["dds_waits"]} of {row["n"]} | {goal} |')
    lines += ['', 'Columns after the first: medians, in s. imports, model load, backends '
              "(export + compile, or the cache read) and first frame (the tracker's time for "
              "it) are the node's own `start-up:` log lines; node ready is the process's age "
              'when the backends were ready (its subscriptions are created right after); image '
              "sub. matched is when the camera's publisher matched the node's image "
              'subscription (Fast DDS discovery), since the Popen. DDS waits: starts whose '
              f'subscription matched more than {DDS_WAIT_S:g} s after the node was ready.']
    if any(_dds_wait(run) for run in results['runs']):
        lines[-1] += (" With Fast DDS's defaults the new participant (the node) sometimes learns "
                      "of the camera only from the camera's next periodic announcement (3 s "
                      'apart): two bare rclpy processes in this namespace show the same, and a '
                      'camera announcing every 0.5 s removes it. It is DDS, not the node.')
    else:
        lines[-1] += ' No start of this run waited for DDS discovery.'
    leads = sorted({r.get('camera_lead_s', 0.0) for r in results['runs']} - {0.0})
    if leads:
        lines[-1] += (f' In the tables "the camera running S s before the node starts" '
                      f'(`--camera-lead`, here {", ".join(f"{v:g}" for v in leads)} s) the '
                      "camera's driver has run for a while when the node's process starts, as "
                      'when a node restarts on a robot; in the others they start together.')
    lines += ['', 'Models:', '']
    lines += [f'* {m["label"]}: {m["what"]}' for m in results['models']]
    lines += ['', 'The backends line of the last warm start of each model:', '']
    for model in GOALS_S:
        warm = [r for r in results['runs'] if r['model'] == model and r['condition'] == 'warm'
                and 'backends_line' in r]
        if warm:
            lines.append(f'* {model}: `{warm[-1]["backends_line"]}`')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    """Run the trials; write ``benchmarks/NAME.json`` and ``.md``; print the report."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--trials', type=int, default=3)
    parser.add_argument('--name', default='startup')
    parser.add_argument('--layout', default=str(LAYOUT),
                        help="the conformance layout JSON (the authors' 192x640 checkpoint)")
    parser.add_argument('--timeout', type=float, default=120.0)
    parser.add_argument('--models', default=','.join(GOALS_S),
                        help='comma-separated labels of the models to start')
    parser.add_argument('--conditions', default=','.join(CONDITIONS),
                        help='comma-separated, of off, cold, warm (warm after cold)')
    parser.add_argument('--camera-announce', default='0,0.5',
                        help="comma-separated seconds between the camera's DDS participant "
                             "announcements (0: Fast DDS's default, 3 s)")
    parser.add_argument('--camera-lead', default='0',
                        help='comma-separated seconds the camera publishes before the node '
                             "starts (0: they start together; a robot's camera usually runs "
                             'long before a node restarts)')
    parser.add_argument('--inner', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.inner:
        return inner(args.inner)
    start, load_start = time.monotonic(), os.getloadavg()
    runs = []
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        models = [m for m in make_models(scratch, Path(args.layout))
                  if m['label'] in args.models.split(',')]
        announcements = [float(v) for v in args.camera_announce.split(',')]
        profiles = {v: camera_profile(scratch, v) if v else None for v in announcements}
        variants = [(announce_s, float(lead)) for announce_s in announcements
                    for lead in args.camera_lead.split(',')]
        for trial in range(args.trials):
            for announce_s, lead_s in variants:
                for model in models:
                    cache = scratch / f'cache_{len(runs)}'
                    for condition in [c for c in CONDITIONS if c in args.conditions.split(',')]:
                        folder = scratch / f'run_{len(runs)}'
                        folder.mkdir()
                        result = run_once(model, 'none' if condition == 'off' else str(cache),
                                          folder, args.timeout, profiles[announce_s], lead_s)
                        result.update(model=model['label'], condition=condition,
                                      trial=trial + 1, dds=_dds_label(announce_s, lead_s),
                                      camera_lead_s=lead_s)
                        runs.append(result)
                        print(json.dumps({k: v for k, v in result.items() if k != 'log_tail'}),
                              flush=True)
    results = {'command': 'python benchmarks/startup.py ' + ' '.join(argv or sys.argv[1:]),
               'wall_s': time.monotonic() - start, 'cpus': os.cpu_count(),
               'cpu': _cpu_model(),
               'load_start': list(load_start), 'load_end': list(os.getloadavg()),
               'models': models, 'runs': runs, 'summary': summarise(runs)}
    out = REPO / 'benchmarks' / args.name
    out.with_suffix('.json').write_text(json.dumps(results, indent=1) + '\n')
    report = render(results)
    out.with_suffix('.md').write_text(report)
    print(report)
    return 0


if __name__ == '__main__':
    sys.exit(main())
