"""Experiment 3: the iterative egomotion started from a perturbed initial pose, per pass."""

import time
from typing import Callable, Optional, Sequence

import numpy as np
import torch

from tcsfm_ros.experiments.model import (along_axis, axis_coordinate, egomotion,
                                         FORWARD, Model, model_depth, pose_error,
                                         true_xi, YAW)
from tcsfm_ros.experiments.pairs import Pair
from tcsfm_ros.experiments.results import clock, ExperimentResult, plotter, Table


# -- 3. initial pose perturbation ------------------------------------------------------------

def perturbation(model: Model, pairs: Sequence[Pair],
                 forward_offsets_m: Sequence[float] = (-1.0, -0.5, 0.0, 0.5, 1.0),
                 yaw_offsets_deg: Sequence[float] = (-2.0, -1.0, 0.0, 1.0, 2.0),
                 iterations: int = 8,
                 progress: Optional[Callable[[str], None]] = None) -> ExperimentResult:
    """Start the iterative egomotion from a perturbed initial pose; error after every pass.

    The default start is the identity (pass 1 sees the raw pair). A perturbed start is
    ``xi^0 = offset`` along one axis (:func:`along_axis` applied to zero: forward motion in m,
    yaw in deg), so pass 1 already sees the source warped with it. Reported: the mean absolute
    error along the perturbed axis (forward motion error in m, yaw error in deg) of ``xi^0``
    (pass 0) and of each pass, and the same for the default start. If the feedback coupling
    pulls the estimate back, the rows converge towards the default start's row.
    """
    start = time.perf_counter()
    axes = ((FORWARD, list(forward_offsets_m), 'm'), (YAW, list(yaw_offsets_deg), 'deg'))
    errors = {axis: {offset: [] for offset in [None] + offsets} for axis, offsets, _ in axes}
    records = []
    for index, pair in enumerate(pairs):
        depth = model_depth(model, pair)
        truth = true_xi(model, pair)
        zero = torch.zeros_like(truth)
        for axis, offsets, _ in axes:
            for offset in [None] + offsets:
                if offset is None:
                    initial, estimate = zero, egomotion(model, pair, depth, iterations)
                else:
                    initial = along_axis(model, zero, [offset], axis)
                    estimate = egomotion(model, pair, depth, iterations, initial_xi=initial)
                path = [abs(axis_coordinate(model, xi, truth, axis))
                        for xi in [initial] + estimate.xi_per_pass]
                errors[axis][offset].append(path)
                records.append({'axis': axis, 'offset': offset, 'abs_error_per_pass': path,
                                'final': pose_error(model, estimate.xi, pair).as_dict(),
                                **pair.describe()})
        clock(progress, f'perturbation: pair {index + 1}/{len(pairs)}')
    tables, series = [], {'iterations': iterations, 'axes': []}
    for axis, offsets, unit in axes:
        rows, lines = [], []
        for offset in [None] + offsets:
            curve = np.asarray(errors[axis][offset], dtype=np.float64).mean(axis=0).tolist()
            label = 'default start (identity, raw pair)' if offset is None else \
                f'{offset:+g} {unit}'
            rows.append([label] + curve)
            lines.append({'offset': offset, 'label': label, 'mean_abs_error': curve})
        what = 'forward motion error (m)' if axis == FORWARD else 'yaw error (deg)'
        tables.append(Table(f'{axis} offset of the initial pose: mean |{what}| after each pass',
                            ['initial pose'] + ['pass 0 (start)'] +
                            [f'pass {n}' for n in range(1, iterations + 1)], rows,
                            ['{}'] + ['{:.3f}'] * (iterations + 1)))
        series['axes'].append({'axis': axis, 'unit': unit, 'what': what, 'lines': lines})
    summary = (f'Model {model.name}, {iterations} passes (trained with '
               f'{model.trained_iterations}), {len(pairs)} held-out stride-1 pairs, model depth, '
               'no PFT. The initial pose xi^0 is the identity moved by the offset (forward: m of '
               'extra forward motion; yaw: deg about the camera y axis); pass 0 is the error '
               'of xi^0 itself, which includes the true motion. An offset of 0 is a zero '
               'initial pose, i.e. the default start up to resampling at the identity.')
    return ExperimentResult('perturbation', 'Initial pose perturbation', summary, tables, series,
                            records, time.perf_counter() - start)


@plotter('perturbation')
def _plot_perturbation(plt, series):
    figure, axes = plt.subplots(1, len(series['axes']), figsize=(10, 3.4))
    passes = list(range(series['iterations'] + 1))
    for axis, part in zip(np.atleast_1d(axes), series['axes']):
        for line in part['lines']:
            style = 'k--' if line['offset'] is None else '-o'
            axis.plot(passes, line['mean_abs_error'], style, label=line['label'], markersize=3)
        axis.set_title(f'{part["axis"]} offset: mean |{part["what"]}|', fontsize=9)
        axis.set_xlabel('pass (0 = initial pose)', fontsize=8)
        axis.set_xticks(passes)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=6)
    return figure
