"""Experiment 4, the depth-scale response: the predicted translation with the depth times k."""

import math
import time
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np
import torch

from tcsfm_ros.core.coupling import target_T_source_from_vector
from tcsfm_ros.experiments.model import (egomotion, Model, model_depth,
                                         photometric_losses, true_xi)
from tcsfm_ros.experiments.pairs import Pair, spread
from tcsfm_ros.experiments.results import clock, ExperimentResult, mean, plotter, Table


# -- 4. depth-scale response -----------------------------------------------------------------

def photometric_optimum_scale(model: Model, pair: Pair, depth: torch.Tensor,
                              xi: torch.Tensor, low: float = 0.2, high: float = 5.0,
                              points: int = 11, refinements: int = 3) -> float:
    """Return the factor ``s`` on the translation of ``xi`` that minimises the photometric loss.

    ``xi`` ``[1,6]`` has its translation part scaled by ``s`` (rotation kept; for ``se3_exp``
    this scales the translation of the transform exactly), searched on a logarithmic grid over
    ``[low, high]`` and refined ``refinements`` times around the best point.
    """
    centre, width = math.sqrt(low * high), math.log(high / low) / 2
    best = centre
    for _ in range(refinements + 1):
        factors = np.exp(np.linspace(math.log(centre) - width, math.log(centre) + width,
                                     points))
        candidates = xi.repeat(points, 1)
        candidates[:, :3] *= torch.tensor(factors, dtype=xi.dtype, device=xi.device)[:, None]
        values = photometric_losses(model, pair, depth, candidates)
        best = float(factors[int(np.argmin(values))])
        centre, width = best, 2 * width / (points - 1)
    return best


def depth_scale_response(models: Sequence[Model], pairs: Sequence[Pair],
                         scales: Sequence[float] = (0.5, 0.75, 1.0, 1.5, 2.0),
                         reference_pairs: int = 4,
                         progress: Optional[Callable[[str], None]] = None) -> ExperimentResult:
    """Scale the model's depth by ``k`` and report the predicted translation-norm ratio.

    Per pair, ratio = ``|t(k D)| / |t(D)|`` after each pass (each model at its trained pass
    count, no PFT). Pass 1 never sees the depth, so its ratio is exactly 1; a tightly coupled
    model's later passes should move the ratio towards ``k``. ``reference``: also the factor
    on the true translation that minimises the photometric loss with the exact depth scaled
    by ``k`` (:func:`photometric_optimum_scale`, relative to ``k = 1``), which the warp's scale
    invariance makes ``k`` up to the search resolution: the answer a perfect coupling gives;
    computed on ``reference_pairs`` of the pairs (0: not at all).
    """
    start = time.perf_counter()
    scales = [float(k) for k in scales]
    rows, records, series = [], [], {'scales': scales, 'lines': [], 'reference': None}
    for model in models:
        passes = model.trained_iterations
        ratios = {k: [] for k in scales}
        norms = {k: [] for k in scales}
        for pair in pairs:
            depth = model_depth(model, pair)
            per_scale = {k: [float(torch.linalg.norm(
                target_T_source_from_vector(xi.double(), model.config.model.parameterisation)
                [0, :3, 3])) * model.unit_m
                for xi in egomotion(model, pair, k * depth, passes).xi_per_pass]
                for k in scales}
            base = per_scale[1.0] if 1.0 in per_scale else None
            for k in scales:
                norms[k].append(per_scale[k][-1])
                if base is not None:
                    ratios[k].append([a / max(b, 1e-12) for a, b in zip(per_scale[k], base)])
                records.append({'model': model.name, 'k': k, 'norm_m_per_pass': per_scale[k],
                                **pair.describe()})
        clock(progress, f'depth-scale: {model.name}: {len(pairs)} pairs')
        line = {'model': model.name, 'trained_iterations': passes, 'ratio_per_pass': [],
                'ratio_final': [], 'ratio_final_std': []}
        for k in scales:
            per_pass = np.asarray(ratios[k]).mean(axis=0).tolist() if ratios[k] else \
                [float('nan')] * passes
            final = [r[-1] for r in ratios[k]]
            line['ratio_per_pass'].append(per_pass)
            line['ratio_final'].append(mean(final))
            line['ratio_final_std'].append(float(np.std(final)) if final else float('nan'))
            rows.append([model.name, k, len(pairs), mean(norms[k]), per_pass[0],
                         per_pass[min(1, passes - 1)] if passes > 1 else None,
                         line['ratio_final'][-1], line['ratio_final_std'][-1]])
        series['lines'].append(line)
    tables = [Table('Predicted translation-norm ratio |t(kD)| / |t(D)| (means over pairs)',
                    ['model', 'k', 'pairs', 'mean |t| (m)', 'ratio after pass 1',
                     'ratio after pass 2', 'ratio after last pass', 'std (last pass)'],
                    rows, ['{}', '{:g}', '{}', '{:.3f}', '{:.3f}', '{:.3f}', '{:.3f}',
                           '{:.3f}'])]
    reference = spread(pairs, reference_pairs) if reference_pairs > 0 else []
    if reference and models:
        series['reference'], table = _reference(models[0], reference, scales, progress)
        tables.append(table)
    summary = (f'{len(pairs)} held-out stride-1 pairs; the model depth of the target is '
               'multiplied by k before the egomotion passes (no PFT, forward direction). Tight '
               'coupling predicts ratio = k after the feedback passes; a 1-pass model has no '
               'D->E coupling (ratio 1 by construction).')
    return ExperimentResult('depth-scale', 'Depth-scale response', summary, tables, series,
                            records, time.perf_counter() - start)


def _reference(model: Model, reference: Sequence[Pair], scales: Sequence[float],
               progress) -> Tuple[List[float], Table]:
    """Return the photometric-optimum ratio per ``k`` (exact depth times k) and its table.

    The ratio is the translation factor minimising the photometric loss with the exact depth
    scaled by ``k`` (:func:`photometric_optimum_scale`), relative to ``k = 1``, averaged over
    the ``reference`` pairs; NaN when ``scales`` lacks 1.
    """
    optimum = {k: [] for k in scales}
    for pair in reference:
        truth = true_xi(model, pair)
        exact = pair.target_depth / model.unit_m
        for k in scales:
            optimum[k].append(photometric_optimum_scale(model, pair, k * exact, truth))
    clock(progress, 'depth-scale: photometric optimum with the exact depth')
    base = np.asarray(optimum[1.0]) if 1.0 in optimum else None
    reference_rows, values = [], []
    for k in scales:
        ratio = mean(np.asarray(optimum[k]) / base) if base is not None else float('nan')
        values.append(ratio)
        reference_rows.append([k, ratio])
    return values, Table(f'Reference ({len(reference)} pairs): translation factor '
                         'minimising the photometric loss with the exact depth scaled by k '
                         '(relative to k = 1; ideal = k)',
                         ['k', 'photometric-optimum ratio'], reference_rows,
                         ['{:g}', '{:.3f}'])


@plotter('depth-scale')
def _plot_depth_scale(plt, series):
    figure, axis = plt.subplots(1, 1, figsize=(5, 3.6))
    scales = series['scales']
    axis.plot(scales, scales, 'k:', label='ratio = k (ideal coupling)')
    axis.plot(scales, [1.0] * len(scales), color='grey', linestyle='--', label='ratio = 1')
    for line in series['lines']:
        axis.errorbar(scales, line['ratio_final'], yerr=line['ratio_final_std'], fmt='-o',
                      capsize=3, markersize=4, label=f'{line["model"]}')
    if series.get('reference'):
        axis.plot(scales, series['reference'], 'x', color='red', markersize=7,
                  label='photometric optimum, exact depth x k')
    axis.set_xlabel('depth scale k', fontsize=8)
    axis.set_ylabel('|t(kD)| / |t(D)|', fontsize=8)
    axis.tick_params(labelsize=7)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=6)
    return figure
