"""The ``contention`` section of ``tcsfm bench``: bag replay alone and beside other processes.

``tcsfm replay`` of a bag (the KITTI 06 excerpt of the test data) runs as a process of its own,
the way the node would, in three situations: alone; beside one single-thread busy loop; beside
one 2-thread PyTorch matmul loop (a detector on the same robot; PyTorch's defaults, so its
OpenMP pool spins as any other program's would). Each competitor is started by the benchmark
before the replay, bounded in time, and stopped as soon as the replay ends. Every situation
runs ``trials`` times, because the effect of two thread pools on the same cores comes and goes
with the scheduler. Per trial: the wall time of the replay, the mean and max per-frame time
(``frame_wall`` of its ``metrics.json``) and the largest difference of its trajectory from the
first trial alone (m). Per situation: the slowdown of each trial against the median of the
trials alone, and the worst trial.

Variants compare the waiting policy and the backends: torch with OpenMP's default spinning
(``GOMP_SPINCOUNT=300000``, what an unset ``OMP_WAIT_POLICY`` gives), torch with the passive
policy ``tcsfm`` now asks for, and each installed runtime of ``inference.backend``.

The bench knows no command line: the argv of one ``tcsfm replay`` comes from its caller
(``replay_command``; ``tcsfm bench`` hands in :func:`tcsfm_ros.cli.bench.replay_command`).
"""

import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Callable, Dict, List, Optional

import numpy as np

#: The competitors: a name and the Python code of a loop bounded by ``LIMIT`` seconds.
COMPETITORS = {
    'busy loop, 1 thread': ('import time\nend = time.monotonic() + LIMIT\n'
                            'while time.monotonic() < end:\n    pass\n'),
    'PyTorch matmul loop, 2 threads': (
        'import time\nimport torch\ntorch.set_num_threads(2)\n'
        'a = torch.randn(1024, 1024)\nend = time.monotonic() + LIMIT\n'
        'while time.monotonic() < end:\n    a @ a\n'),
}
#: Seconds a competitor gets to start (import torch) before the replay starts.
COMPETITOR_START_S = 2.0
#: OpenMP's own default spin count, which an unset OMP_WAIT_POLICY gives.
DEFAULT_SPIN = {'GOMP_SPINCOUNT': '300000'}


def variants(installed: List[str]) -> List[Dict[str, object]]:
    """Return the variants measured: torch spinning, torch passive, each installed runtime."""
    rows = [{'name': 'torch, OpenMP default spinning (before)', 'backend': 'torch',
             'env': dict(DEFAULT_SPIN, OMP_WAIT_POLICY='PASSIVE')},
            {'name': 'torch, OMP_WAIT_POLICY=PASSIVE (now)', 'backend': 'torch',
             'env': {'OMP_WAIT_POLICY': 'PASSIVE'}}]
    for backend in installed:
        if backend != 'torch':
            rows.append({'name': f'{backend}, no spinning', 'backend': backend,
                         'env': {'OMP_WAIT_POLICY': 'PASSIVE'}})
    return rows


#: ``(bag, out folder, inference.backend, inference.threads, max frames or None) -> argv`` of
#: one ``tcsfm replay`` process that writes ``metrics.json`` and ``odom_T_base.kitti.txt``.
ReplayCommand = Callable[[str, Path, str, int, Optional[int]], List[str]]


def start_competitor(name: str, limit_s: float) -> subprocess.Popen:
    """Start the competitor ``name`` of :data:`COMPETITORS`, a process bounded by ``limit_s``.

    It runs with OpenMP's defaults (the waiting settings of this process dropped), as another
    program on the robot would; the caller terminates it when the measurement ends.
    """
    dropped = ('OMP_WAIT_POLICY', 'GOMP_SPINCOUNT', 'OMP_NUM_THREADS')
    env = {k: v for k, v in os.environ.items() if k not in dropped}
    code = COMPETITORS[name].replace('LIMIT', repr(float(limit_s)))
    return subprocess.Popen([sys.executable, '-c', code], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def replay_once(replay_command: ReplayCommand, bag: str, out: Path, variant, threads: int,
                max_frames: Optional[int], timeout_s: float) -> Dict[str, object]:
    """Run ``tcsfm replay`` once in a process of its own; return its timing and trajectory."""
    env = {k: v for k, v in os.environ.items() if k not in ('OMP_WAIT_POLICY', 'GOMP_SPINCOUNT')}
    env.update(variant['env'], OMP_NUM_THREADS=str(threads))
    command = replay_command(bag, out, variant['backend'], threads, max_frames)
    started = time.perf_counter()
    try:
        child = subprocess.run(command, env=env, capture_output=True, text=True,
                               timeout=timeout_s)
    except subprocess.TimeoutExpired:  # a stalled trial is a result, not a crash
        return {'wall_s': timeout_s, 'process_s': timeout_s, 'frame_mean_ms': float('nan'),
                'frame_max_ms': float('nan'), 'frames': 0, 'timed_out': True,
                'trajectory': None}
    process_s = time.perf_counter() - started
    if child.returncode != 0:
        raise RuntimeError(f'replay failed ({child.returncode}): {child.stderr[-2000:]}')
    metrics = json.loads((out / 'metrics.json').read_text())
    frame = metrics['timings_ms']['frame_wall']
    return {'wall_s': metrics['wall_s'], 'process_s': process_s, 'timed_out': False,
            'frame_mean_ms': frame['mean'], 'frame_max_ms': frame['max'],
            'frames': frame['count'],
            'trajectory': np.loadtxt(out / 'odom_T_base.kitti.txt').reshape(-1, 3, 4)}


def run_variant(replay_command: ReplayCommand, bag: str, variant, threads: int, trials: int,
                max_frames: Optional[int], timeout_s: float) -> Dict[str, object]:
    """Run one variant alone and beside each competitor, ``trials`` times each."""
    results = {}
    with tempfile.TemporaryDirectory() as folder:
        for situation in ['alone'] + list(COMPETITORS):
            rows = []
            for trial in range(trials):
                competitor = None if situation == 'alone' else start_competitor(situation,
                                                                                timeout_s)
                try:
                    if competitor is not None:
                        time.sleep(COMPETITOR_START_S)
                    rows.append(replay_once(replay_command, bag,
                                            Path(folder) / f'{len(results)}_{trial}', variant,
                                            threads, max_frames, timeout_s))
                finally:
                    if competitor is not None:
                        competitor.terminate()
                        competitor.wait(timeout=30)
            results[situation] = rows
    return _summarise(variant, results)


def _summarise(variant, results) -> Dict[str, object]:
    first = results['alone'][0]['trajectory']
    alone_s = float(np.median([row['wall_s'] for row in results['alone']]))
    out = {'variant': variant['name'], 'backend': variant['backend'], 'env': variant['env'],
           'situations': {}}
    for situation, rows in results.items():
        trials = []
        for row in rows:
            same_shape = row['trajectory'] is not None and row['trajectory'].shape == first.shape
            difference = float(np.abs(row['trajectory'][:, :, 3] - first[:, :, 3]).max()) \
                if same_shape else float('inf')
            trials.append({k: v for k, v in row.items() if k != 'trajectory'} | {
                'slowdown': row['wall_s'] / alone_s, 'trajectory_difference_m': difference})
        worst = max(trials, key=lambda t: t['wall_s'])
        out['situations'][situation] = {
            'trials': trials, 'mean_frame_ms': float(np.mean([t['frame_mean_ms']
                                                              for t in trials])),
            'max_frame_ms': float(max(t['frame_max_ms'] for t in trials)),
            'worst_slowdown': worst['slowdown'], 'worst_wall_s': worst['wall_s'],
            'max_trajectory_difference_m': max(t['trajectory_difference_m'] for t in trials)}
    return out


def contention_section(quick: bool, threads: int, bag: Optional[str],
                       replay_command: Optional[ReplayCommand]) -> Dict[str, object]:
    """Run the ``contention`` section on ``bag`` (skipped without one or a ``replay_command``)."""
    from tcsfm_ros.core.backends import available_backends
    if not bag or not Path(bag).exists():
        return {'skipped': f'no bag to replay ({bag or "--data DIR with bags/kitti06_0-50"})'}
    if replay_command is None:
        return {'skipped': 'no replay command (tcsfm bench gives the one of tcsfm replay)'}
    trials, max_frames, timeout_s = (1, 4, 300.0) if quick else (3, None, 600.0)
    chosen = variants(available_backends())
    if quick:
        chosen = chosen[1:2]
    started = time.perf_counter()
    runs = [run_variant(replay_command, bag, v, threads, trials, max_frames, timeout_s)
            for v in chosen]
    return {'bag': str(bag), 'threads': threads, 'trials': trials, 'max_frames': max_frames,
            'competitors': list(COMPETITORS), 'cores': len(os.sched_getaffinity(0)),
            'runs': runs, 'wall_s': time.perf_counter() - started}


def contention_tables(section) -> List[str]:
    """Return the markdown of the section (one that was run: the report says why one was not)."""
    lines = [f'`tcsfm replay {section["bag"]}` as its own process, {section["threads"]} '
             f'threads, {section["trials"]} trial(s) per situation on {section["cores"]} '
             f'cores; slowdown = wall time / the median alone; trajectory difference against '
             f'the first trial alone.', '',
             '| variant | situation | mean / max ms per frame | slowdown per trial | worst | '
             'trajectory difference m |', '|---|---|---|---|---|---|']
    for run in section['runs']:
        for situation, s in run['situations'].items():
            per_trial = ', '.join(f'{t["slowdown"]:.2f}x' for t in s['trials'])
            lines.append(f'| {run["variant"]} | {situation} | {s["mean_frame_ms"]:.1f} / '
                         f'{s["max_frame_ms"]:.1f} | {per_trial} | {s["worst_slowdown"]:.2f}x '
                         f'({s["worst_wall_s"]:.1f} s) | '
                         f'{s["max_trajectory_difference_m"]:.1e} |')
    return lines
