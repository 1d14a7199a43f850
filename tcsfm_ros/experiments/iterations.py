"""Experiment 1, the iteration ablation: train iterations x test iterations x PFT off/on."""

import time
from typing import Callable, Optional, Sequence

from tcsfm_ros.experiments.model import (egomotion, METRICS, Model, model_depth,
                                         photometric_loss, pose_error)
from tcsfm_ros.experiments.pairs import Pair
from tcsfm_ros.experiments.results import clock, ExperimentResult, mean, plotter, Table


# -- 1. iteration ablation -------------------------------------------------------------------

def iteration_ablation(models: Sequence[Model], pairs: Sequence[Pair],
                       test_iterations: Sequence[int] = (1, 2, 4, 8),
                       pft: Sequence[bool] = (False, True), pft_epochs: Optional[int] = None,
                       progress: Optional[Callable[[str], None]] = None) -> ExperimentResult:
    """Evaluate each model with each test-iteration count, without and with PFT.

    Without PFT the depth does not depend on the pass count, so one run with the most passes
    gives every shorter run (pass ``n`` of a longer run is the ``n``-pass result). With PFT the
    fine-tuning objective uses the test-iteration count, so each count is a separate run.
    The photometric loss uses the depth the pose was estimated with (refined under PFT).
    """
    start = time.perf_counter()
    test_iterations = sorted({int(t) for t in test_iterations})
    rows, records, series = [], [], {'test_iterations': test_iterations, 'lines': []}
    for model in models:
        for fine_tune in pft:
            per_count = {t: [] for t in test_iterations}
            for index, pair in enumerate(pairs):
                if not fine_tune:
                    depth = model_depth(model, pair)
                    estimate = egomotion(model, pair, depth, max(test_iterations))
                for t in test_iterations:
                    if fine_tune:
                        depth = model_depth(model, pair, True, t, pft_epochs)
                        xi = egomotion(model, pair, depth, t).xi
                    else:
                        xi = estimate.xi_per_pass[t - 1]
                    record = dict(pose_error(model, xi, pair).as_dict(),
                                  photometric=photometric_loss(model, pair, depth, xi))
                    per_count[t].append(record)
                    records.append(dict(record, model=model.name, test_iterations=t,
                                        pft=fine_tune, **pair.describe()))
                clock(progress, f'iterations: {model.name} PFT {"on" if fine_tune else "off"}'
                                f' pair {index + 1}/{len(pairs)}')
            line = {'model': model.name, 'trained_iterations': model.trained_iterations,
                    'pft': fine_tune}
            for key, _ in METRICS:
                line[key] = [mean(r[key] for r in per_count[t]) for t in test_iterations]
            series['lines'].append(line)
            for i, t in enumerate(test_iterations):
                rows.append([model.name, model.trained_iterations, t,
                             'on' if fine_tune else 'off', len(pairs)]
                            + [line[key][i] for key, _ in METRICS])
    epochs = pft_epochs or (models[0].config.pft.epochs if models else 0)
    summary = (f'{len(pairs)} held-out stride-1 pairs (forward direction, no forward/inverse '
               f'averaging). PFT: per pair, {epochs} Adam steps on the depth encoder with the '
               f'PFT loss on (target, source), using the test-iteration count in its objective. '
               'Errors are means over the pairs against the ground-truth relative motion.')
    table = Table('Iteration ablation (means over pairs)',
                  ['model', 'train iter', 'test iter', 'PFT', 'pairs']
                  + [label for _, label in METRICS],
                  rows, ['{}', '{}', '{}', '{}', '{}', '{:.3f}', '{:.2f}', '{:.3f}', '{:.4f}'])
    return ExperimentResult('iterations', 'Iterations: train x test x PFT', summary, [table],
                            series, records, time.perf_counter() - start)


@plotter('iterations')
def _plot_iterations(plt, series):
    figure, axes = plt.subplots(1, 4, figsize=(13, 3.2))
    for line in series['lines']:
        style = '-o' if not line['pft'] else '--s'
        label = f'{line["model"]}, PFT {"on" if line["pft"] else "off"}'
        for axis, (key, title) in zip(axes, METRICS):
            axis.plot(series['test_iterations'], line[key], style, label=label, markersize=4)
            axis.set_title(title, fontsize=9)
    for axis in axes:
        axis.set_xscale('log', base=2)
        axis.set_xticks(series['test_iterations'])
        axis.set_xticklabels([str(t) for t in series['test_iterations']])
        axis.set_xlabel('test iterations', fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=6)
    return figure
