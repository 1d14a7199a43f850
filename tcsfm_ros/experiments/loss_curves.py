"""Experiment 5: the photometric loss along one pose axis around the truth, passes marked."""

import time
from typing import Callable, Optional, Sequence

import numpy as np

from tcsfm_ros.experiments.model import (along_axis, axis_coordinate, egomotion,
                                         FORWARD, Model, model_depth, photometric_loss,
                                         photometric_losses, true_xi, YAW)
from tcsfm_ros.experiments.pairs import Pair
from tcsfm_ros.experiments.results import clock, ExperimentResult, plotter, Table


# -- 5. 1-D photometric loss curves ----------------------------------------------------------

def loss_curves(model: Model, pairs: Sequence[Pair], forward_range_m: float = 1.0,
                yaw_range_deg: float = 3.0, points: int = 41, iterations: Optional[int] = None,
                exact: bool = True,
                progress: Optional[Callable[[str], None]] = None) -> ExperimentResult:
    """Photometric loss along forward translation and yaw around the true pose, passes marked.

    For each pair the true pose vector (:func:`true_xi`) is moved along one axis
    (:func:`along_axis`, offsets in ``[-range, range]``) and the source is warped with the
    model's depth (and, with ``exact``, the exact depth) into the target. Each pass's
    prediction is placed at its offset from the truth along the axis (:func:`axis_coordinate`);
    its other components differ from the truth, so its full loss (also reported) is not the
    curve's value there. Curves and markers are means over the pairs.
    """
    start = time.perf_counter()
    iterations = iterations or model.trained_iterations
    axes = ((FORWARD, np.linspace(-forward_range_m, forward_range_m, points), 'm'),
            (YAW, np.linspace(-yaw_range_deg, yaw_range_deg, points), 'deg'))
    gathered = {axis: {'model': [], 'exact': [], 'offsets': [], 'losses': []}
                for axis, _, _ in axes}
    records = []
    for index, pair in enumerate(pairs):
        depth = model_depth(model, pair)
        truth = true_xi(model, pair)
        estimate = egomotion(model, pair, depth, iterations)
        for axis, offsets, _ in axes:
            moved = along_axis(model, truth, offsets, axis)
            curve = photometric_losses(model, pair, depth, moved)
            gathered[axis]['model'].append(curve)
            if exact:
                gathered[axis]['exact'].append(photometric_losses(
                    model, pair, pair.target_depth / model.unit_m, moved))
            at = [axis_coordinate(model, xi, truth, axis) for xi in estimate.xi_per_pass]
            full = [photometric_loss(model, pair, depth, xi) for xi in estimate.xi_per_pass]
            gathered[axis]['offsets'].append(at)
            gathered[axis]['losses'].append(full)
            records.append({'axis': axis, 'curve': curve.tolist(), 'prediction_offsets': at,
                            'prediction_losses': full, **pair.describe()})
        clock(progress, f'loss-curves: pair {index + 1}/{len(pairs)}')
    series = {'iterations': iterations, 'axes': []}
    minimum_rows, pass_rows = [], []
    for axis, offsets, unit in axes:
        part = gathered[axis]
        mean_model = np.mean(part['model'], axis=0)
        mean_exact = np.mean(part['exact'], axis=0) if part['exact'] else None
        marker_offsets = np.mean(part['offsets'], axis=0)
        marker_losses = np.interp(marker_offsets, offsets, mean_model)
        full_losses = np.mean(part['losses'], axis=0)
        series['axes'].append({
            'axis': axis, 'unit': unit, 'offsets': offsets.tolist(),
            'model_depth': mean_model.tolist(),
            'exact_depth': None if mean_exact is None else mean_exact.tolist(),
            'marker_offsets': marker_offsets.tolist(), 'marker_losses': marker_losses.tolist()})
        minimum_rows.append([f'{axis} ({unit})', float(offsets[np.argmin(mean_model)]),
                             None if mean_exact is None else
                             float(offsets[np.argmin(mean_exact)]),
                             float(np.interp(0.0, offsets, mean_model)),
                             float(offsets[1] - offsets[0])])
        for n in range(iterations):
            pass_rows.append([f'{axis} ({unit})', n + 1, float(marker_offsets[n]),
                              float(np.mean(np.abs(np.asarray(part['offsets'])[:, n]))),
                              float(marker_losses[n]), float(full_losses[n])])
    tables = [
        Table('Minimum of the mean 1-D loss curve (offset from the true pose)',
              ['axis', 'argmin, model depth', 'argmin, exact depth', 'loss at truth (model depth)',
               'grid step'], minimum_rows, ['{}', '{:+.3f}', '{:+.3f}', '{:.4f}', '{:.3f}']),
        Table("Each pass's prediction along the axis (offset from the true pose)",
              ['axis', 'pass', 'mean offset', 'mean |offset|', 'curve loss at mean offset',
               'full loss of the prediction'], pass_rows,
              ['{}', '{}', '{:+.3f}', '{:.3f}', '{:.4f}', '{:.4f}'])]
    summary = (f'Model {model.name}, {iterations} passes, {len(pairs)} held-out stride-1 pairs. '
               'The true relative pose is moved along one axis (forward: m of extra forward '
               'motion; yaw: deg about the camera y axis) and the photometric loss of the '
               'warped source is computed with the model depth (solid) and the exact depth '
               "(dashed); curves are means over the pairs; markers are the passes' mean "
               'offsets, placed on the model-depth curve.')
    return ExperimentResult('loss-curves', '1-D photometric loss curves', summary, tables,
                            series, records, time.perf_counter() - start)


@plotter('loss-curves')
def _plot_loss_curves(plt, series):
    figure, axes = plt.subplots(1, len(series['axes']), figsize=(10, 3.4))
    for axis, part in zip(np.atleast_1d(axes), series['axes']):
        axis.plot(part['offsets'], part['model_depth'], '-', label='model depth')
        if part['exact_depth'] is not None:
            axis.plot(part['offsets'], part['exact_depth'], '--', label='exact depth')
        axis.axvline(0.0, color='k', linewidth=0.8, alpha=0.5)
        axis.plot(part['marker_offsets'], part['marker_losses'], 'o', color='red',
                  markersize=4, label='passes')
        for n, (x, y) in enumerate(zip(part['marker_offsets'], part['marker_losses'])):
            axis.annotate(str(n + 1), (x, y), textcoords='offset points', xytext=(3, 4),
                          fontsize=7, color='red')
        axis.set_xlabel(f'{part["axis"]} offset from the true pose ({part["unit"]})',
                        fontsize=8)
        axis.set_ylabel('photometric loss', fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=6)
    return figure
