"""The ``speed`` section of ``tcsfm bench``: per-stage latency, FLOP rate and the paper's ratios.

ROS-free (what ``benchmarks/gpu.sh`` runs on a GPU): the dense reference rates (fp32 2048^3
matmul; bf16 8192^3 on a GPU), per-stage latency (median, p90) of the authors' full
architecture at 192x640 (random weights: timing does not depend on the values) and of the
shipped model's architecture at its own resolution, for 1, 2, 4 and 8 egomotion passes; model
FLOPs per frame against the reference rate; one PFT epoch; the whole tracker per frame with
the photometric pose refinement off and on; and the before/after of the inference-mode,
channels-last, batched forward/inverse and cached-grid options. Times in ms.
"""

import os
from pathlib import Path
import platform
from typing import Dict

from tcsfm_ros.bench.timing import count_flops, measure, reference_rate, summary
from tcsfm_ros.bench.workload import (has_refine_setting, pft_epoch, PFT_EPOCH_CONTENT,
                                      preprocess_fn, refine_cost, tracker_stream, Variant,
                                      VARIANTS, Workload)

#: Egomotion pass counts every stage is timed for.
PASSES = (1, 2, 4, 8)
#: The paper's runtimes on a Titan V (ms): 1-iteration network, 4-iteration network, PFT epoch.
PAPER_MS = {'one_pass': 18.0, 'four_pass': 27.0, 'pft_epoch': 32.0}


def speed_at(model, device, reps: int, pft_reps: int, pft_epochs: int, tracker_frames: int,
             label: str, variants: bool = True) -> Dict[str, object]:
    """Measure every stage, the FLOPs and the variants of one model config on one device.

    ``tracker_per_frame_4_pass`` is the whole tracker with the pose refinement off (where the
    build has the setting) and ``refine_per_frame_4_pass`` the same frames with it on
    (:func:`~tcsfm_ros.bench.workload.refine_cost`).
    """
    import torch

    from tcsfm_ros.core.coupling import source_T_target_from_vector
    from tcsfm_ros.core.geometry.camera import clear_pixel_grids
    from tcsfm_ros.core.geometry.warp import inverse_warp
    work = Workload(model, device)
    refine = has_refine_setting()
    before = VARIANTS[0]
    # The tracker's mode after the speed-ups: inference_mode when PFT is off, NCHW.
    after = Variant('tracker (after)', inference_mode=True)
    out = {'label': label, 'model': model_dict(model),
           'weights': 'random (build_networks): the cost does not depend on the values'}
    stages = {}
    stages['preprocess'] = summary(measure(preprocess_fn(model, device), device, reps))
    with torch.inference_mode():
        stages['depth_forward'] = summary(measure(
            lambda: work.depth_network(work.target), device, reps))
        stacked = torch.cat([torch.cat([work.target, work.source], 1),
                             torch.cat([work.source, work.target], 1)])
        stages['egomotion_network_call_fwd_inv'] = summary(measure(
            lambda: work.egomotion_network(stacked), device, reps))
        xi = torch.zeros(2, 6, device=device)
        xi[:, 2] = -0.5
        pose = source_T_target_from_vector(xi, model.parameterisation)
        both = torch.cat([work.source, work.target])
        depths = torch.cat([work.depth, work.depth])
        ks = torch.cat([work.k, work.k])
        stages['warp_fwd_inv'] = summary(measure(
            lambda: inverse_warp(both, depths, pose, ks, work.convention), device, reps))

        def uncached_warp():
            clear_pixel_grids()
            return inverse_warp(both, depths, pose, ks, work.convention)
        stages['warp_fwd_inv_grid_rebuilt'] = summary(measure(uncached_warp, device, reps))
    egomotion, frame, forward_only, flops = {}, {}, {}, {}
    for passes in PASSES:
        egomotion[passes] = summary(measure(work.frame_fn(passes, after, with_depth=False),
                                            device, reps))
        frame[passes] = summary(measure(work.frame_fn(passes, after), device, reps))
        flops[passes] = count_flops(work.frame_fn(passes, after))
    for passes in (1, 4):
        forward_only[passes] = summary(measure(work.frame_fn(passes, after, forward_only=True),
                                               device, reps))
    stages['egomotion_passes_fwd_inv'] = {str(p): v for p, v in egomotion.items()}
    stages['depth_plus_egomotion_fwd_inv'] = {str(p): v for p, v in frame.items()}
    stages['depth_plus_egomotion_forward_only'] = {str(p): v for p, v in forward_only.items()}
    stages['pft_epoch'] = pft_epoch(work, pft_reps, pft_epochs)
    stages['pft_epoch']['contains'] = PFT_EPOCH_CONTENT
    out['stages'] = stages
    out['flops_per_frame'] = {str(p): v for p, v in flops.items()}
    out['flops_depth_forward'] = count_flops(lambda: work.depth_network(work.target))
    out['tracker_per_frame_4_pass'] = tracker_stream(work, device, tracker_frames,
                                                     refine='off' if refine else None)
    if refine:
        out['refine_per_frame_4_pass'] = refine_cost(work, device, tracker_frames,
                                                     out['tracker_per_frame_4_pass'])
    if variants:
        rows = []
        for variant in VARIANTS:
            networks = work.networks_for(variant)
            stats = summary(measure(work.frame_fn(4, variant, networks=networks), device, reps))
            rows.append(dict(stats, variant=variant.name))
        base = rows[0]['median_ms']
        for row in rows:
            row['speedup_vs_before'] = base / row['median_ms']
        out['variants_depth_plus_4_pass'] = rows
    out['before_after_note'] = (f'"before" = {before.name}: the tracker before the speed-ups; '
                                '"after" = inference_mode + channels_last + cached weights (the '
                                'tracker now, PFT off)')
    return out


def model_dict(model) -> Dict[str, object]:
    return {'image_height': model.image_height, 'image_width': model.image_width,
            'encoder_width': model.encoder_width,
            'egomotion_channels': list(model.egomotion_channels)}


def derived(speed: Dict[str, object], reference: Dict[str, float]) -> Dict[str, object]:
    """Compute the ratios and throughputs of one :func:`speed_at` result from its own numbers."""
    stages = speed['stages']
    frame = stages['depth_plus_egomotion_fwd_inv']
    ego = stages['egomotion_passes_fwd_inv']
    forward_only = stages['depth_plus_egomotion_forward_only']
    out = {
        'four_over_one_depth_plus_egomotion': frame['4']['median_ms'] / frame['1']['median_ms'],
        'four_over_one_depth_plus_egomotion_forward_only':
            forward_only['4']['median_ms'] / forward_only['1']['median_ms'],
        'four_over_one_egomotion_only': ego['4']['median_ms'] / ego['1']['median_ms'],
        'pft_epoch_over_four_pass_forward':
            stages['pft_epoch']['median_ms'] / frame['4']['median_ms'],
        'paper_four_over_one': PAPER_MS['four_pass'] / PAPER_MS['one_pass'],
        'paper_pft_epoch_over_four_pass': PAPER_MS['pft_epoch'] / PAPER_MS['four_pass'],
    }
    throughput = {}
    for passes, flops in speed['flops_per_frame'].items():
        rate = flops / (frame[passes]['median_ms'] * 1e6)
        throughput[passes] = {'gflop_per_frame': flops / 1e9, 'gflops_per_s': rate,
                              'fraction_of_reference': rate / reference['gflops_per_s']}
    depth_rate = speed['flops_depth_forward'] / (stages['depth_forward']['median_ms'] * 1e6)
    out['throughput'] = throughput
    out['depth_forward_gflops_per_s'] = depth_rate
    out['depth_forward_fraction_of_reference'] = depth_rate / reference['gflops_per_s']
    out['reference'] = reference['what']
    return out


def speed_section(device, quick: bool) -> Dict[str, object]:
    """Run the ``speed`` section on ``device`` (the full architecture and the shipped one).

    With torch's pools as :func:`~tcsfm_ros.bench.run.run_bench` sized them (``threads``).
    """
    import torch

    from tcsfm_ros.core.config import ModelConfig
    if quick:
        reps, pft_reps, pft_epochs, frames = 3, 2, 2, 3
        configs = [('tiny (quick test)', ModelConfig(image_height=64, image_width=192,
                                                     encoder_width=8,
                                                     egomotion_channels=(8,) * 7))]
        matmuls = [('float32', 256)]
    else:
        reps, pft_reps, pft_epochs, frames = 15, 5, 3, 10
        if device.type == 'cuda':
            reps, pft_reps, pft_epochs, frames = 50, 10, 5, 30
        configs = [('authors architecture 192x640 (default ModelConfig)', ModelConfig()),
                   ('shipped architecture 64x192 (config/train_synthetic.yaml)', ModelConfig(
                       image_height=64, image_width=192, encoder_width=16,
                       egomotion_channels=(16, 16, 32, 32, 64, 64, 64)))]
        matmuls = [('float32', 2048)]
        if device.type == 'cuda':
            matmuls.append(('bfloat16', 8192))
    result = {'device': device_name(device), 'threads': torch.get_num_threads(),
              'torch': torch.__version__, 'references': {}}
    for dtype, size in matmuls:
        result['references'][f'{dtype}_{size}'] = reference_rate(device, dtype, size,
                                                                 10 if not quick else 3)
    reference = result['references'][f'{matmuls[-1][0]}_{matmuls[-1][1]}']
    runs = []
    for label, model in configs:
        speed = speed_at(model, device, reps, pft_reps, pft_epochs, frames, label)
        speed['derived'] = derived(speed, reference)
        runs.append(speed)
    # The reference again after the model runs: how much the machine's rate drifted.
    dtype, size = matmuls[-1]
    result['reference_after'] = reference_rate(device, dtype, size, 10 if not quick else 3)
    result['runs'] = runs
    return result


def device_name(device) -> str:
    import torch
    if device.type == 'cuda':
        return torch.cuda.getdevice_name(device)
    name = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                name = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return f'CPU: {name} ({os.cpu_count()} cores visible)'
