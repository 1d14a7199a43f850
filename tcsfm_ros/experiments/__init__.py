"""The paper's experiments on held-out synthetic pairs, as tables (markdown) and plots (PNG).

Five experiments (DESIGN.md section 5), each a pure function returning an
:class:`ExperimentResult` that :func:`write_result` turns into ``NAME.md``, ``NAME.png`` and
``NAME.json``:

* :func:`iteration_ablation` -- train iterations x test iterations x PFT off/on;
* :func:`frame_skip` -- pose error against the frame stride of the pair;
* :func:`perturbation` -- the iterative egomotion started from a perturbed initial pose,
  error after every pass;
* :func:`depth_scale_response` -- the predicted translation norm when the depth is scaled by
  ``k`` (tight coupling: the ratio follows ``k``; a 1-pass model: exactly 1);
* :func:`loss_curves` -- the photometric loss along one pose axis (forward translation, yaw)
  around the ground truth, with each pass's prediction marked.

Conventions. A pair is ``(source = frame t, target = frame t + stride)``, the tracker's causal
order. ``xi`` approximates ``log(target_T_source)`` in the model's parameterisation and depth
unit (:mod:`tcsfm_ros.core.coupling`); the ground truth ``target_T_source`` comes from the
rendered ``world_T_camera`` (m). Every pose here is the *forward* direction only (the source
warped into the target, :func:`~tcsfm_ros.core.coupling.iterative_egomotion`), without the
tracker's forward/inverse averaging, so that each pass's vector is what the photometric loss
of that pass sees. The photometric loss is :func:`tcsfm_ros.core.losses.photometric_error` of
the source warped with :func:`tcsfm_ros.core.geometry.warp.inverse_warp` (the model's weights
of L1 and SSIM), averaged over the valid pixels: the tracker's quality figure.

Pose errors: rotation error = angle of ``R_est^T R_gt`` (deg); translation direction error =
angle between the translations (deg); translation norm error = ``| |t_est| - |t_gt| |`` (m,
the estimate in the model's unit times ``model.depth_unit_m``).
"""

from tcsfm_ros.experiments.depth_scale import (depth_scale_response,
                                               photometric_optimum_scale)
from tcsfm_ros.experiments.frame_skip import frame_skip
from tcsfm_ros.experiments.iterations import iteration_ablation
from tcsfm_ros.experiments.loss_curves import loss_curves
from tcsfm_ros.experiments.model import (along_axis, axis_coordinate, egomotion,
                                         load_model, Model, model_depth,
                                         photometric_loss, photometric_losses,
                                         pose_error, PoseError, true_xi)
from tcsfm_ros.experiments.pairs import (heldout_segments, make_pairs, Pair,
                                         PathLike, Segment, segment_starts, spread)
from tcsfm_ros.experiments.perturbation import perturbation
from tcsfm_ros.experiments.results import (ExperimentResult, EXPERIMENTS, Table,
                                           write_plot, write_result)
from tcsfm_ros.experiments.run import run_experiments, Settings

__all__ = ['along_axis', 'axis_coordinate', 'depth_scale_response', 'egomotion', 'EXPERIMENTS',
           'ExperimentResult', 'frame_skip', 'heldout_segments', 'iteration_ablation',
           'load_model', 'loss_curves', 'make_pairs', 'Model', 'model_depth', 'Pair',
           'PathLike', 'perturbation', 'photometric_loss', 'photometric_losses',
           'photometric_optimum_scale', 'pose_error', 'PoseError', 'run_experiments',
           'Segment', 'segment_starts', 'Settings', 'spread', 'Table', 'true_xi',
           'write_plot', 'write_result']
