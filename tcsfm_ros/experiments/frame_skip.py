"""Experiment 2, frame skip: the pose error against the frame stride of the pair."""

import time
from typing import Callable, Optional, Sequence

import numpy as np

from tcsfm_ros.experiments.model import (egomotion, Model, model_depth,
                                         photometric_loss, pose_error)
from tcsfm_ros.experiments.pairs import make_pairs, Segment
from tcsfm_ros.experiments.results import clock, ExperimentResult, mean, plotter, Table


# -- 2. frame skip ---------------------------------------------------------------------------

def frame_skip(models: Sequence[Model], segments: Sequence[Segment],
               strides: Sequence[int] = (1, 2, 3, 4), device='cpu',
               progress: Optional[Callable[[str], None]] = None) -> ExperimentResult:
    """Pose error of pairs ``(t, t + stride)`` for each stride, each model at its own passes.

    The models were trained on stride-1 windows; larger strides mean larger motions (and
    smaller overlap) than any training pair had.
    """
    start = time.perf_counter()
    rows, records, series = [], [], {'strides': list(strides), 'lines': []}
    for model in models:
        line = {'model': model.name, 'trained_iterations': model.trained_iterations}
        for key in ('rotation_deg', 'translation_direction_deg', 'translation_norm_error_m',
                    'relative_norm_error', 'photometric', 'motion_m'):
            line[key] = []
        for stride in strides:
            found = []
            for pair in make_pairs(segments, model.config.model, stride, device):
                depth = model_depth(model, pair)
                xi = egomotion(model, pair, depth, model.trained_iterations).xi
                error = pose_error(model, xi, pair)
                loss = photometric_loss(model, pair, depth, xi)
                record = dict(error.as_dict(), photometric=loss,
                              relative_norm_error=error.translation_norm_error_m
                              / max(error.true_translation_norm_m, 1e-9))
                found.append(record)
                records.append(dict(record, model=model.name, stride=stride, **pair.describe()))
            clock(progress, f'frame-skip: {model.name} stride {stride}: {len(found)} pairs')
            means = {key: mean(r[key] for r in found) for key in
                     ('rotation_deg', 'translation_direction_deg', 'translation_norm_error_m',
                      'relative_norm_error', 'photometric', 'true_translation_norm_m')}
            for key in ('rotation_deg', 'translation_direction_deg',
                        'translation_norm_error_m', 'relative_norm_error', 'photometric'):
                line[key].append(means[key])
            line['motion_m'].append(means['true_translation_norm_m'])
            median_direction = float(np.nanmedian([r['translation_direction_deg']
                                                   for r in found])) if found else float('nan')
            rows.append([model.name, stride, len(found), means['true_translation_norm_m'],
                         means['rotation_deg'], means['translation_direction_deg'],
                         median_direction,
                         means['translation_norm_error_m'], 100 * means['relative_norm_error'],
                         means['photometric']])
        series['lines'].append(line)
    summary = (f'Pairs (t, t + stride) from {len(segments)} held-out segments of '
               f'{len(segments[0].indices) if segments else 0} frames; each model at its '
               'trained iteration count, no PFT, forward direction. Trained on stride 1 only.')
    table = Table('Frame-skip generalisation (means over pairs)',
                  ['model', 'stride', 'pairs', 'true motion (m)', 'rotation error (deg)',
                   'translation direction error (deg)', 'median direction error (deg)',
                   'translation norm error (m)', 'relative norm error (%)', 'photometric loss'],
                  rows, ['{}', '{}', '{}', '{:.2f}', '{:.3f}', '{:.2f}', '{:.2f}', '{:.3f}',
                         '{:.1f}', '{:.4f}'])
    return ExperimentResult('frame-skip', 'Frame-skip generalisation', summary, [table], series,
                            records, time.perf_counter() - start)


@plotter('frame-skip')
def _plot_frame_skip(plt, series):
    keys = (('rotation_deg', 'rotation error (deg)'),
            ('translation_direction_deg', 'translation direction error (deg)'),
            ('relative_norm_error', 'relative translation norm error'))
    figure, axes = plt.subplots(1, 3, figsize=(11, 3.2))
    for line in series['lines']:
        for axis, (key, title) in zip(axes, keys):
            axis.plot(series['strides'], line[key], '-o', label=line['model'], markersize=4)
            axis.set_title(title, fontsize=9)
    for axis in axes:
        axis.set_xticks(series['strides'])
        axis.set_xlabel('frame stride', fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    return figure
