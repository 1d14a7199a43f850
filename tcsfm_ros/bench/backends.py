"""The ``backends`` section of ``tcsfm bench``: depth + 4-pass egomotion per inference backend.

For the authors' architecture at 192x640 and the shipped one at its own size, every installed
backend of ``inference.backend`` (:mod:`tcsfm_ros.core.backends`) runs the tracker's per-frame
network work: the depth forward and the 4-pass feedback-coupled egomotion in both directions
(batched, with the final warp; the warp in torch for every backend). Samples are interleaved
(one of each backend in turn), so drifting machine load hits every backend alike. Reported per
backend: median and p90 ms, GFLOP/s (the FLOPs torch's counter gives for the same work), the
fraction of the float32 2048^3 matmul rate measured in the same section, the speed-up over
torch, and the largest difference from torch (depth relative, pose absolute) on the same
inputs. Random weights: the cost does not depend on the values.
"""

from typing import Dict, List

from tcsfm_ros.bench.timing import count_flops, measure, reference_rate, summary
from tcsfm_ros.bench.workload import Variant, Workload

#: The tracker's way of running the networks (PFT off): inference mode, channels-last.
TRACKER = Variant('tracker', inference_mode=True, channels_last=True)


def _runners(work: Workload, threads: int) -> Dict[str, tuple]:
    """Return ``{backend: (depth, egomotion, target, source)}`` for every installed backend."""
    import torch

    from tcsfm_ros.core.backends import available_backends, network_runner
    from tcsfm_ros.core.threads import ThreadSettings
    settings = ThreadSettings(threads, 1)
    depth, egomotion, target, source = work.networks_for(TRACKER)
    runners = {'torch': (depth, egomotion, target, source)}
    model = work.model
    for backend in available_backends():
        if backend == 'torch':
            continue
        size = (model.image_height, model.image_width)
        runners[backend] = (
            network_runner(work.depth_network, backend, torch.zeros(1, 3, *size), 'depth',
                           settings),
            network_runner(work.egomotion_network, backend, torch.zeros(2, 6, *size),
                           'egomotion', settings), work.target, work.source)
    return runners


def _difference(work: Workload, runners, backend) -> Dict[str, float]:
    """Return the backend's largest difference from torch on the workload's frames."""
    reference = work.frame_fn(4, TRACKER, networks=runners['torch'])()
    other = work.frame_fn(4, TRACKER, networks=runners[backend])()
    depth_net, other_net = runners['torch'][0], runners[backend][0]
    import torch
    with torch.inference_mode():
        sigma, other_sigma = depth_net(work.target), other_net(work.target)
    return {'depth_relative': float(((other_sigma - sigma).abs() / sigma.abs()).max()),
            'pose_4_pass_abs': float(max((o.xi - r.xi).abs().max()
                                         for o, r in zip(other, reference)))}


def backends_at(model, device, reps: int, threads: int, label: str,
                reference) -> Dict[str, object]:
    """Time depth + 4-pass egomotion on every installed backend for one model config."""
    work = Workload(model, device)
    runners = _runners(work, threads)
    calls = {name: work.frame_fn(4, TRACKER, networks=networks)
             for name, networks in runners.items()}
    samples = {name: [] for name in calls}
    for call in calls.values():  # warm-up (the first OpenVINO call compiles)
        measure(call, device, 0, warmup=2)
    for _ in range(reps):
        for name, call in calls.items():
            samples[name] += measure(call, device, 1, warmup=0)
    flops = count_flops(work.frame_fn(4, TRACKER))
    out = {'label': label, 'model': {'image_height': model.image_height,
                                     'image_width': model.image_width,
                                     'encoder_width': model.encoder_width},
           'gflop_per_frame': flops / 1e9, 'backends': {}}
    torch_ms = summary(samples['torch'])['median_ms']
    for name, values in samples.items():
        stats = summary(values)
        rate = flops / (stats['median_ms'] * 1e6)
        row = dict(stats, gflops_per_s=rate,
                   fraction_of_reference=rate / reference['gflops_per_s'],
                   speedup_over_torch=torch_ms / stats['median_ms'])
        if name != 'torch':
            row['difference_from_torch'] = _difference(work, runners, name)
        out['backends'][name] = row
    return out


def backends_section(device, quick: bool, threads: int) -> Dict[str, object]:
    """Run the ``backends`` section (CPU only: ONNX Runtime and OpenVINO run on the CPU)."""
    from tcsfm_ros.core.backends import available_backends, BACKENDS
    from tcsfm_ros.core.config import ModelConfig
    if device.type != 'cpu':
        return {'skipped': f'the CPU backends are compared on the CPU, not {device}'}
    if quick:
        reps, size = 3, 256
        configs = [('tiny (quick test)', ModelConfig(image_height=64, image_width=192,
                                                     encoder_width=8,
                                                     egomotion_channels=(8,) * 7))]
    else:
        reps, size = 15, 2048
        configs = [('authors architecture 192x640', ModelConfig()),
                   ('shipped architecture 64x192', ModelConfig(
                       image_height=64, image_width=192, encoder_width=16,
                       egomotion_channels=(16, 16, 32, 32, 64, 64, 64)))]
    reference = reference_rate(device, 'float32', size, 3 if quick else 10)
    installed = available_backends()
    out = {'threads': threads, 'reference': reference, 'installed': installed,
           'not_installed': [b for b in BACKENDS if b not in installed], 'runs': []}
    for label, model in configs:
        out['runs'].append(backends_at(model, device, reps, threads, label, reference))
    out['reference_after'] = reference_rate(device, 'float32', size, 3 if quick else 10)
    return out


def fastest_exact(run, depth_tol: float = 1e-4, pose_tol: float = 1e-5) -> str:
    """Return the fastest backend of a run whose outputs are within the tolerances of torch."""
    exact = [(row['median_ms'], name) for name, row in run['backends'].items()
             if name == 'torch' or (row['difference_from_torch']['depth_relative'] <= depth_tol
                                    and row['difference_from_torch']['pose_4_pass_abs']
                                    <= pose_tol)]
    return min(exact)[1]


def backend_tables(section) -> List[str]:
    """Return the markdown of a section that ran (the report says why a skipped one did not)."""
    ref = section['reference']
    lines = [f'Threads per backend: {section["threads"]} intra-op, 1 inter-op. Reference: '
             f'{ref["what"]}, {ref["gflops_per_s"]:.1f} GFLOP/s (median; '
             f'{section["reference_after"]["gflops_per_s"]:.1f} again after the runs). Not '
             f'installed: {", ".join(section["not_installed"]) or "none"}.', '']
    for run in section['runs']:
        lines += [f'### {run["label"]}', '',
                  f'Depth + 4-pass egomotion (forward + inverse, final warp): '
                  f'{run["gflop_per_frame"]:.3f} GFLOP per frame. Fastest backend within '
                  f'1e-4 / 1e-5 of torch: **{fastest_exact(run)}**.', '',
                  '| backend | median / p90 ms | GFLOP/s | fraction of the matmul rate | '
                  'speed-up over torch | max difference from torch (depth rel., pose) |',
                  '|---|---|---|---|---|---|']
        for name, row in run['backends'].items():
            diff = row.get('difference_from_torch')
            diff = '–' if diff is None else (f'{diff["depth_relative"]:.1e}, '
                                             f'{diff["pose_4_pass_abs"]:.1e}')
            lines.append(f'| {name} | {row["median_ms"]:.2f} / {row["p90_ms"]:.2f} | '
                         f'{row["gflops_per_s"]:.1f} | {100 * row["fraction_of_reference"]:.1f}'
                         f' % | {row["speedup_over_torch"]:.2f}x | {diff} |')
        lines.append('')
    return lines
