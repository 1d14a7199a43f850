"""``tcsfm bench`` as a library call: run the sections, write ``NAME.json`` and ``NAME.md``.

:func:`run_bench` runs the sections a :class:`BenchSettings` selects and returns the results
dict; :func:`write_results` writes it (and the markdown report, with the GPU figures committed
next to it as ``gpu_*.json``).

The bench knows no command line and no ROS: the processes two sections measure are started by
what its caller hands in (``tcsfm bench``, :mod:`tcsfm_ros.cli.bench`): ``replay_command``,
the argv of one ``tcsfm replay`` (``contention``), and ``node_driver``, which runs the ROS
harness of :mod:`tcsfm_ros.ros.bench_node` (``node``).
"""

import dataclasses
import json
import os
from pathlib import Path
import platform
import subprocess
import time
from typing import Callable, Dict, List, Optional, Sequence

from tcsfm_ros.bench.accuracy import accuracy_section, BenchError, kitti_root
from tcsfm_ros.bench.backends import backends_section
from tcsfm_ros.bench.contention import contention_section, ReplayCommand
from tcsfm_ros.bench.geometry import geometry_section
from tcsfm_ros.bench.node import node_section
from tcsfm_ros.bench.report import render, TARGETS, verdicts
from tcsfm_ros.bench.speed import PAPER_MS, speed_section

#: The sections, in the order they run.
SECTIONS = ('speed', 'backends', 'contention', 'geometry', 'node', 'accuracy')
#: The bag the contention section replays, under the ``data`` folder.
CONTENTION_BAG = 'bags/kitti06_0-50'


@dataclasses.dataclass(frozen=True)
class BenchSettings:
    """What one ``tcsfm bench`` run measures.

    Attributes:
        sections: a subset of :data:`SECTIONS`.
        quick: tiny sizes and few repetitions (a test of the machinery, not figures to quote).
        device: ``cpu | cuda | cuda:N | auto``.
        threads: ``torch.set_num_threads``.
        model: checkpoint of the accuracy section (None: the shipped model).
        data: the test-data folder holding ``kitti_odometry/`` (needed by ``accuracy``) and
            ``bags/kitti06_0-50`` (replayed by ``contention``, which is skipped without it).
        command: the command line recorded in the results.

    """

    sections: Sequence[str] = SECTIONS
    quick: bool = False
    device: str = 'cpu'
    threads: int = 2
    model: Optional[str] = None
    data: Optional[str] = None
    command: str = 'tcsfm bench'

    def check(self) -> None:
        """Raise :class:`BenchError` for an unknown section or a missing ``data`` folder."""
        unknown = sorted(set(self.sections) - set(SECTIONS))
        if unknown:
            raise BenchError(f'unknown section(s) {unknown} (known: {SECTIONS})')
        if 'accuracy' in self.sections:
            kitti_root(self.data)


def _conditions() -> Dict[str, object]:
    """Record what else ran on the machine (training jobs contaminate CPU timings)."""
    others = []
    try:
        listing = subprocess.run(['pgrep', '-af', 'tcsfm train'], capture_output=True,
                                 text=True, timeout=10).stdout
        others = [line for line in listing.splitlines() if 'pgrep' not in line]
    except (OSError, subprocess.SubprocessError):
        pass
    load = os.getloadavg() if hasattr(os, 'getloadavg') else None
    return {'unix_time': time.time(), 'host_cpus': os.cpu_count(),
            'load_average_1_5_15': list(load) if load else None,
            'tcsfm_train_processes': len(others), 'python': platform.python_version()}


def run_bench(settings: BenchSettings, replay_command: Optional[ReplayCommand] = None,
              node_driver: Optional[Callable[[Dict[str, object]], Dict[str, object]]] = None
              ) -> Dict[str, object]:
    """Run the selected sections and return the results dict (see :func:`write_results`).

    ``replay_command``: the argv of one ``tcsfm replay``
    (:data:`~tcsfm_ros.bench.contention.ReplayCommand`); ``node_driver``: runs the node
    benchmark of one spec (:func:`~tcsfm_ros.bench.node.node_section`). Without one, its
    section is skipped and says so.
    """
    import torch

    from tcsfm_ros.core.device import select_device
    settings.check()
    device = select_device(settings.device)
    torch.set_num_threads(settings.threads)  # once, for every section run in this process
    results = {'command': settings.command, 'quick': settings.quick,
               'threads': settings.threads, 'conditions_before': _conditions(),
               'targets': TARGETS, 'paper_ms_titan_v': PAPER_MS}
    started = time.perf_counter()
    if 'speed' in settings.sections:
        print('speed ...', flush=True)
        results['speed'] = speed_section(device, settings.quick)
    if 'backends' in settings.sections:
        print('backends ...', flush=True)
        results['backends'] = backends_section(device, settings.quick, settings.threads)
    if 'contention' in settings.sections:
        print('contention ...', flush=True)
        bag = str(Path(settings.data) / CONTENTION_BAG) if settings.data else None
        results['contention'] = contention_section(settings.quick, settings.threads, bag,
                                                   replay_command)
    if 'geometry' in settings.sections:
        print('geometry ...', flush=True)
        results['geometry'] = geometry_section(settings.quick, settings.data)
    if 'node' in settings.sections:
        print('node ...', flush=True)
        results['node'] = node_section(settings.quick, settings.threads, node_driver)
    if 'accuracy' in settings.sections:
        print('accuracy ...', flush=True)
        results['accuracy'] = accuracy_section(settings.quick, settings.model, settings.data)
    results['conditions_after'] = _conditions()
    results['wall_s'] = time.perf_counter() - started
    results['verdicts'] = verdicts(results)
    return results


def write_results(results: Dict[str, object], out, name: str,
                  markdown: bool = True) -> List[Path]:
    """Write ``out/NAME.json`` (and ``out/NAME.md`` with ``markdown``); return the paths.

    The markdown report includes the GPU figures of any ``out/gpu_*.json``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    json_path = out / f'{name}.json'
    json_path.write_text(json.dumps(results, indent=1, default=_plain) + '\n')
    written = [json_path]
    if markdown:
        md_path = out / f'{name}.md'
        md_path.write_text(render(results, _load_gpu(out)))
        written.append(md_path)
    return written


def _load_gpu(out: Path) -> List[Dict[str, object]]:
    found = []
    for path in sorted(out.glob('gpu_*.json')):
        try:
            found.append(dict(json.loads(path.read_text()), file=path.name))
        except (OSError, ValueError):
            continue
    return found


def _plain(value):
    if hasattr(value, 'item'):
        return value.item()
    if dataclasses.is_dataclass(value):
        return dataclasses.asdict(value)
    raise TypeError(f'not JSON serialisable: {type(value).__name__}')
