"""All the paper's experiments in one run (what ``tcsfm experiment`` calls)."""

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, List, Optional, Sequence, Tuple

from tcsfm_ros.experiments.depth_scale import depth_scale_response
from tcsfm_ros.experiments.frame_skip import frame_skip
from tcsfm_ros.experiments.iterations import iteration_ablation
from tcsfm_ros.experiments.loss_curves import loss_curves
from tcsfm_ros.experiments.model import Model
from tcsfm_ros.experiments.pairs import make_pairs, PathLike, Segment, spread
from tcsfm_ros.experiments.perturbation import perturbation
from tcsfm_ros.experiments.results import ExperimentResult, EXPERIMENTS, write_result


# -- all of them -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Settings:
    """Sizes of a run of the experiments (defaults: ``tcsfm experiment all`` in minutes).

    Attributes:
        frames: held-out frames in total (``frames // (max(strides) + 1)`` segments).
        strides: frame strides of the frame-skip experiment.
        test_iterations: test-iteration counts of the ablation.
        ablation_pairs: stride-1 pairs of the ablation (PFT is the costly part).
        pft_epochs: PFT epochs (None: the checkpoint's).
        perturbation_iterations: passes of the perturbation experiment.
        forward_offsets_m, yaw_offsets_deg: initial-pose offsets.
        scales: depth scales.
        reference_pairs: pairs of the depth-scale photometric-optimum reference.
        curve_pairs: pairs of the loss curves.
        curve_points: grid points per loss curve.

    """

    frames: int = 40
    strides: Tuple[int, ...] = (1, 2, 3, 4)
    test_iterations: Tuple[int, ...] = (1, 2, 4, 8)
    ablation_pairs: int = 8
    pft_epochs: Optional[int] = None
    perturbation_iterations: int = 8
    forward_offsets_m: Tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    yaw_offsets_deg: Tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    scales: Tuple[float, ...] = (0.5, 0.75, 1.0, 1.5, 2.0)
    reference_pairs: int = 4
    curve_pairs: int = 8
    curve_points: int = 41


def run_experiments(names: Sequence[str], model: Model, segments: Sequence[Segment],
                    out: PathLike, settings: Settings = Settings(),
                    model_1iter: Optional[Model] = None, device='cpu',
                    progress: Optional[Callable[[str], None]] = None) -> List[ExperimentResult]:
    """Run the named experiments (:data:`EXPERIMENTS`) and write each into ``out``.

    ``model`` is the main (multi-iteration) model; ``model_1iter``, when given, joins the
    iteration ablation, the frame-skip and the depth-scale experiments. With more than one
    experiment, ``out/experiments.md`` collects their markdown.
    """
    unknown = [name for name in names if name not in EXPERIMENTS]
    if unknown:
        raise ValueError(f'unknown experiments {unknown}; choose from {list(EXPERIMENTS)}')
    models = [m for m in (model_1iter, model) if m is not None]
    pairs = make_pairs(segments, model.config.model, 1, device)
    if not pairs:
        raise ValueError('no stride-1 pairs: the segments are empty')
    results = []
    for name in names:
        if name == 'iterations':
            result = iteration_ablation(models, spread(pairs, settings.ablation_pairs),
                                        settings.test_iterations, pft_epochs=settings.pft_epochs,
                                        progress=progress)
        elif name == 'frame-skip':
            result = frame_skip(models, segments, settings.strides, device, progress)
        elif name == 'perturbation':
            result = perturbation(model, pairs, settings.forward_offsets_m,
                                  settings.yaw_offsets_deg, settings.perturbation_iterations,
                                  progress)
        elif name == 'depth-scale':
            result = depth_scale_response(models, pairs, settings.scales,
                                          settings.reference_pairs, progress)
        else:
            result = loss_curves(model, spread(pairs, settings.curve_pairs),
                                 points=settings.curve_points, progress=progress)
        write_result(result, out)
        results.append(result)
    if len(results) > 1:
        origin = sorted({s.origin for s in segments})
        header = ['# Paper experiments', '',
                  f'Models: {", ".join(m.name for m in models)}. Held-out data: '
                  f'{len(segments)} segments of {len(segments[0].indices)} frames from seeds '
                  f'{sorted({s.seed for s in segments})} ({"/".join(origin)}).', '']
        Path(out, 'experiments.md').write_text(
            '\n'.join(header) + '\n' + '\n'.join(r.markdown() for r in results))
    return results
