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

from dataclasses import dataclass, field, replace
import json
import math
from pathlib import Path
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
import torch
from torch import nn

from tcsfm_ros.core import losses
from tcsfm_ros.core.checkpoint import load_checkpoint
from tcsfm_ros.core.config import (Config, ModelConfig, Parameterisation, PFTMode,
                                   WarpConventionName)
from tcsfm_ros.core.coupling import (EgomotionEstimate, iterative_egomotion,
                                     source_T_target_from_vector, target_T_source_from_vector)
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.geometry.warp import inverse_warp, WarpConvention
from tcsfm_ros.core.networks.depth import disparity_to_depth
from tcsfm_ros.core.pft import DepthFineTuner
from tcsfm_ros.data.synthetic.kitti import read_calib, read_depth_png, read_poses
from tcsfm_ros.evaluation.heldout import HeldoutSet, load_heldout
from tcsfm_ros.evaluation.scannet import rotation_error_deg, translation_angle_error_deg

PathLike = Union[str, Path]
EXPERIMENTS = ('iterations', 'frame-skip', 'perturbation', 'depth-scale', 'loss-curves')
_FORWARD, _YAW = 'forward', 'yaw'   # the two pose axes of the perturbation and loss curves


# -- held-out data ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Segment:
    """A few consecutive frames of one held-out route.

    Attributes:
        seed: the route.
        indices: frame numbers, consecutive.
        images: per frame ``H x W x 3`` uint8 RGB.
        depths: per frame ``H x W`` float32 exact z-depth (m; the sky holds the depth cap).
        world_T_camera: ``[L,4,4]`` float64 optical-frame poses (m).
        intrinsics: the camera of ``images``.
        origin: ``'disk'`` (read from the rendered set) or ``'rendered'`` (on the fly).

    """

    seed: int
    indices: Tuple[int, ...]
    images: Tuple[np.ndarray, ...]
    depths: Tuple[np.ndarray, ...]
    world_T_camera: np.ndarray
    intrinsics: Intrinsics
    origin: str


def segment_starts(world_T_camera: np.ndarray, count: int, length: int,
                   min_step_m: float = 0.2) -> List[int]:
    """Return up to ``count`` evenly spread first frames of ``length``-frame moving segments.

    A segment qualifies when every frame step in it moves the camera at least ``min_step_m``
    (no stops: a pair without motion has no translation direction).

    Args:
        world_T_camera: ``[N,4,4]`` poses of the route (m).
        count: how many segments.
        length: frames per segment (>= 2).
        min_step_m: least camera motion (m) of every step in a segment.

    """
    steps = np.linalg.norm(np.diff(world_T_camera[:, :3, 3], axis=0), axis=1)
    moving = steps >= min_step_m
    starts = [i for i in range(len(world_T_camera) - length + 1)
              if bool(moving[i:i + length - 1].all())]
    if not starts or count < 1:
        return []
    picks = np.unique(np.round(np.linspace(0, len(starts) - 1, count)).astype(int))
    return [starts[i] for i in picks]


def _stamped(folder: Path, heldout: HeldoutSet, seed: int) -> bool:
    """Whether ``folder`` holds the complete rendered route ``seed`` of ``heldout``."""
    stamp = folder / 'heldout.json'
    if not stamp.exists():
        return False
    try:
        recorded = json.loads(stamp.read_text())
    except (OSError, ValueError):
        return False
    return (recorded == {'seed': seed, 'config_hash': heldout.config_hash()}
            and len(list((folder / 'image_2').glob('*.png'))) == heldout.frames)


def heldout_segments(frames: int = 40, segment_length: int = 5,
                     heldout: Optional[HeldoutSet] = None, root: Optional[PathLike] = None,
                     min_step_m: float = 0.2) -> List[Segment]:
    """Return ``frames // segment_length`` segments spread over the held-out routes.

    Segments go round-robin over the seeds and are spread evenly along each route
    (:func:`segment_starts`). A route is read from ``root/sequences/<seed>/`` when its
    ``heldout.json`` stamp matches the set's config hash and all its frames are there
    (:func:`tcsfm_ros.evaluation.heldout.render_heldout`); otherwise only the needed frames
    are rendered on the fly (never written anywhere).

    Args:
        frames: frames to use in total (>= ``segment_length``).
        segment_length: frames per segment (largest stride + 1).
        heldout: the set (default: :func:`load_heldout`).
        root: the rendered set's folder, or None to always render.
        min_step_m: see :func:`segment_starts`.

    """
    if segment_length < 2 or frames < segment_length:
        raise ValueError(f'need segment_length >= 2 and frames >= segment_length, got '
                         f'{segment_length} and {frames}')
    heldout = heldout or load_heldout()
    count, seeds = frames // segment_length, list(heldout.seeds)
    per_seed = [count // len(seeds) + (i < count % len(seeds)) for i in range(len(seeds))]
    segments = []
    for seed, wanted in zip(seeds, per_seed):
        if wanted == 0:
            continue
        folder = Path(root) / 'sequences' / f'{seed:02d}' if root is not None else None
        if folder is not None and _stamped(folder, heldout, seed):
            poses = read_poses(Path(root) / 'poses' / f'{seed:02d}.txt')
            p0 = read_calib(folder / 'calib.txt')['P0']
            intrinsics = Intrinsics(p0[0, 0], p0[1, 1], p0[0, 2], p0[1, 2], heldout.width,
                                    heldout.height)
            for start in segment_starts(poses, wanted, segment_length, min_step_m):
                indices = tuple(range(start, start + segment_length))
                images = tuple(_read_rgb(folder / 'image_2' / f'{i:06d}.png') for i in indices)
                depths = tuple(read_depth_png(folder / 'depth_2' / f'{i:06d}.png')
                               for i in indices)
                segments.append(Segment(seed, indices, images, depths, poses[list(indices)],
                                        intrinsics, 'disk'))
        else:
            sequence = heldout.sequence(seed)
            poses = sequence.world_T_camera
            for start in segment_starts(poses, wanted, segment_length, min_step_m):
                rendered = [sequence.render(i) for i in range(start, start + segment_length)]
                segments.append(Segment(
                    seed, tuple(f.index for f in rendered), tuple(f.image for f in rendered),
                    tuple(f.depth for f in rendered), np.stack([f.world_T_camera
                                                                for f in rendered]),
                    sequence.intrinsics, 'rendered'))
    return segments


def _read_rgb(path: Path) -> np.ndarray:
    """Read an 8-bit PNG as ``H x W x 3`` RGB."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise OSError(f'cannot read {path}')
    return np.ascontiguousarray(image[..., ::-1])


@dataclass(frozen=True)
class Pair:
    """One image pair at network resolution, with exact depth and motion.

    Attributes:
        seed, source_index, target_index: where it comes from (target = source + stride).
        target, source: ``[1,3,h,w]`` float32 images in [0, 1].
        target_depth: ``[1,1,h,w]`` float32 exact target z-depth (m).
        k: ``[1,3,3]`` float32 intrinsics at ``h x w``.
        target_T_source: ``[1,4,4]`` float64 ground-truth relative motion (m).

    """

    seed: int
    source_index: int
    target_index: int
    target: torch.Tensor
    source: torch.Tensor
    target_depth: torch.Tensor
    k: torch.Tensor
    target_T_source: torch.Tensor

    @property
    def stride(self) -> int:
        """Frames between source and target."""
        return self.target_index - self.source_index

    def describe(self) -> Dict[str, int]:
        """Return where the pair comes from as plain data."""
        return {'seed': self.seed, 'source': self.source_index, 'target': self.target_index}


def make_pairs(segments: Sequence[Segment], model: ModelConfig, stride: int = 1,
               device='cpu') -> List[Pair]:
    """Return every ``(t, t + stride)`` pair of every segment, resized to the model's input.

    Images are resized with area interpolation and the depth with nearest neighbour when the
    segment's size differs from the model's; the intrinsics are rescaled as the tracker does
    (pixel-centre correct, or the authors' plain scaling for their convention).
    """
    if stride < 1:
        raise ValueError(f'stride must be >= 1, got {stride}')
    size = (model.image_width, model.image_height)
    plain = model.warp_convention is WarpConventionName.AUTHORS
    pairs = []
    for segment in segments:
        intrinsics = segment.intrinsics
        if (intrinsics.width, intrinsics.height) != size:
            intrinsics = (intrinsics.scaled_plain if plain else intrinsics.scaled)(*size)
        k = intrinsics.batch_matrix(1, device=device)

        def image(i):
            picture = segment.images[i]
            if picture.shape[1::-1] != size:
                picture = cv2.resize(picture, size, interpolation=cv2.INTER_AREA)
            tensor = torch.from_numpy(np.ascontiguousarray(picture)).to(device)
            return tensor.permute(2, 0, 1)[None].float() / 255.0

        def depth(i):
            values = segment.depths[i]
            if values.shape[::-1] != size:
                values = cv2.resize(values, size, interpolation=cv2.INTER_NEAREST)
            return torch.from_numpy(np.ascontiguousarray(values, np.float32))[None, None].to(
                device)

        for s in range(len(segment.indices) - stride):
            t = s + stride
            target_T_source = np.linalg.inv(segment.world_T_camera[t]) @ \
                segment.world_T_camera[s]
            pairs.append(Pair(segment.seed, segment.indices[s], segment.indices[t], image(t),
                              image(s), depth(t), k,
                              torch.from_numpy(target_T_source)[None].to(device)))
    return pairs


def spread(items: Sequence, count: int) -> List:
    """Return ``count`` items evenly spread over ``items`` (all of them if fewer)."""
    if count >= len(items):
        return list(items)
    picks = np.unique(np.round(np.linspace(0, len(items) - 1, count)).astype(int))
    return [items[i] for i in picks]


# -- a model and what it predicts ------------------------------------------------------------

@dataclass
class Model:
    """Trained networks with the config they were trained with.

    Attributes:
        name: label in tables and plots.
        config: the checkpoint's config (model interpretation, loss, PFT settings).
        depth: depth network ``[B,3,h,w] -> [B,1,h,w]`` sigmoid disparity, eval mode.
        egomotion: egomotion network ``[B,6,h,w] -> [B,6]``, eval mode.

    """

    name: str
    config: Config
    depth: nn.Module
    egomotion: nn.Module

    @property
    def trained_iterations(self) -> int:
        """Egomotion passes the model was trained (and is deployed) with."""
        return self.config.egomotion.iterations

    @property
    def unit_m(self) -> float:
        """Metres per unit of the model's depth and translation."""
        return self.config.model.depth_unit_m


def load_model(path: PathLike, name: Optional[str] = None, device='cpu',
               preset: Optional[str] = None) -> Model:
    """Load a checkpoint (:func:`tcsfm_ros.core.checkpoint.load_checkpoint`) as a :class:`Model`.

    The default name is ``<trained iterations>-iter (step <training step>)``, or with the
    file name when the checkpoint records no step.
    """
    checkpoint = load_checkpoint(path, preset)
    depth, egomotion = checkpoint.networks(device)
    config = checkpoint.config
    if name is None:
        step = checkpoint.metadata.get('step')
        where = f'step {step}' if isinstance(step, int) else Path(path).name
        name = f'{config.egomotion.iterations}-iter ({where})'
    return Model(name, config, depth, egomotion)


def model_depth(model: Model, pair: Pair, pft: bool = False, iterations: Optional[int] = None,
                pft_epochs: Optional[int] = None) -> torch.Tensor:
    """Return the model's target depth ``[1,1,h,w]`` (model unit), optionally after PFT.

    Args:
        model: the networks.
        pair: the pair; PFT fine-tunes on ``(target, [source])``.
        pft: run per-frame parameter fine-tuning (:class:`tcsfm_ros.core.pft.DepthFineTuner`,
            a fresh copy of the trained weights, the checkpoint's PFT settings).
        iterations: egomotion passes inside the PFT objective (default: trained iterations).
        pft_epochs: override the checkpoint's PFT epochs (``average_last`` is capped to it).

    """
    cfg = model.config
    if pft:
        settings = replace(cfg.pft, mode=PFTMode.PER_FRAME)
        if pft_epochs is not None:
            settings = replace(settings, epochs=pft_epochs,
                               average_last=min(settings.average_last, pft_epochs))
        tuner = DepthFineTuner(model.depth, model.egomotion, cfg.model, cfg.loss, settings,
                               iterations or model.trained_iterations)
        sigma = tuner.refine(pair.target, [pair.source], pair.k)
    else:
        with torch.no_grad():
            sigma = model.depth(pair.target)
    _, depth = disparity_to_depth(sigma.detach(), cfg.model.min_depth, cfg.model.max_depth)
    return depth


def egomotion(model: Model, pair: Pair, depth: torch.Tensor, iterations: int,
              initial_xi: Optional[torch.Tensor] = None) -> EgomotionEstimate:
    """Run the forward feedback-coupled egomotion on ``pair`` with target ``depth`` (no grad).

    Args:
        model: the networks.
        pair: the pair.
        depth: ``[1,1,h,w]`` target depth in the model's unit (model, scaled or exact).
        iterations: passes.
        initial_xi: optional ``[1,6]`` start ``xi^0`` (see ``iterative_egomotion``).

    """
    convention = WarpConvention(model.config.model.warp_convention.value)
    with torch.no_grad():
        return iterative_egomotion(model.egomotion, pair.target, pair.source, depth, pair.k,
                                   iterations, model.config.model.parameterisation, convention,
                                   final_warp=False, initial_xi=initial_xi)


def true_xi(model: Model, pair: Pair) -> torch.Tensor:
    """Return the ``[1,6]`` float32 vector whose warp is the ground-truth motion (model unit).

    The inverse of :func:`~tcsfm_ros.core.coupling.source_T_target_from_vector`: ``xi`` with
    ``M(-xi) = source_T_target``, ``M`` the model's vector-to-matrix map.
    """
    motion = pair.target_T_source.clone()
    motion[:, :3, 3] /= model.unit_m
    source_T_target = se3.inverse(motion)
    if Parameterisation(model.config.model.parameterisation) is Parameterisation.SE3_EXP:
        vector = se3.log(source_T_target)
    else:
        vector = se3.euler_mat2vec(source_T_target)
    return (-vector).float()


def along_axis(model: Model, xi: torch.Tensor, offsets: Sequence[float],
               axis: str) -> torch.Tensor:
    """Return ``[M,6]`` copies of ``xi`` ``[1,6]`` moved by each offset along one pose axis.

    ``forward``: offsets in m of extra forward motion (``xi_z -= offset / unit``, forward
    driving has ``t_z < 0``); ``yaw``: offsets in deg added to the rotation about the camera's
    y (down) axis, ``xi_ry``. Both in the coordinates of the model's parameterisation.
    """
    moved = xi.repeat(len(offsets), 1)
    values = torch.tensor(list(offsets), dtype=xi.dtype, device=xi.device)
    if axis == _FORWARD:
        moved[:, 2] -= values / model.unit_m
    elif axis == _YAW:
        moved[:, 4] += torch.deg2rad(values)
    else:
        raise ValueError(f'axis must be {_FORWARD!r} or {_YAW!r}, got {axis!r}')
    return moved


def axis_coordinate(model: Model, xi: torch.Tensor, reference: torch.Tensor,
                    axis: str) -> float:
    """Return the offset of ``xi`` from ``reference`` (both ``[1,6]``) along ``axis``.

    The inverse of :func:`along_axis`: forward in m, yaw in deg.
    """
    difference = (xi - reference)[0]
    if axis == _FORWARD:
        return float(-difference[2]) * model.unit_m
    return math.degrees(float(difference[4]))


@dataclass(frozen=True)
class PoseError:
    """Error of one relative pose against the ground truth (deg, m)."""

    rotation_deg: float
    translation_direction_deg: float
    translation_norm_error_m: float
    translation_norm_m: float
    true_translation_norm_m: float

    def as_dict(self) -> Dict[str, float]:
        """Return the fields as plain data."""
        return {key: float(value) for key, value in vars(self).items()}


def pose_error(model: Model, xi: torch.Tensor, pair: Pair) -> PoseError:
    """Return the :class:`PoseError` of ``xi`` ``[1,6]`` (``~ log(target_T_source)``)."""
    parameterisation = model.config.model.parameterisation
    estimate = target_T_source_from_vector(xi.double(), parameterisation)[0].cpu().numpy()
    truth = pair.target_T_source[0].cpu().numpy()
    t_est, t_true = estimate[:3, 3] * model.unit_m, truth[:3, 3]
    norm, true_norm = float(np.linalg.norm(t_est)), float(np.linalg.norm(t_true))
    return PoseError(float(rotation_error_deg(estimate[:3, :3], truth[:3, :3])),
                     float(translation_angle_error_deg(t_est, t_true)),
                     abs(norm - true_norm), norm, true_norm)


def photometric_losses(model: Model, pair: Pair, depth: torch.Tensor,
                       xis: torch.Tensor) -> np.ndarray:
    """Return the photometric loss of the source warped with each pose of ``xis`` ``[M,6]``.

    One warp (:func:`inverse_warp`) and one loss (:func:`losses.photometric_error` with the
    model's L1/SSIM weights, then :func:`losses.masked_mean` over the valid pixels) per pose;
    ``depth`` ``[1,1,h,w]`` in the model's unit. Returns ``[M]`` float64 (unitless).
    """
    cfg = model.config
    count = xis.shape[0]
    convention = WarpConvention(cfg.model.warp_convention.value)
    with torch.no_grad():
        warp = inverse_warp(pair.source.expand(count, -1, -1, -1),
                            depth.expand(count, -1, -1, -1),
                            source_T_target_from_vector(xis, cfg.model.parameterisation),
                            pair.k.expand(count, -1, -1), convention)
        error = losses.photometric_error(pair.target.expand(count, -1, -1, -1), warp.image,
                                         cfg.loss.l1_weight, cfg.loss.ssim_weight)
        return np.array([float(losses.masked_mean(error[i:i + 1], warp.valid[i:i + 1]))
                         for i in range(count)])


def photometric_loss(model: Model, pair: Pair, depth: torch.Tensor, xi: torch.Tensor) -> float:
    """Return the photometric loss of one pose ``xi`` ``[1,6]`` (as :func:`photometric_losses`)."""
    return float(photometric_losses(model, pair, depth, xi)[0])


# -- results and writers ---------------------------------------------------------------------

@dataclass
class Table:
    """A markdown table: a caption, column names, rows of values, one format per column."""

    caption: str
    columns: Sequence[str]
    rows: List[Sequence[Any]]
    formats: Sequence[str]

    def markdown(self) -> str:
        """Return GitHub markdown: the caption in bold, then the table."""
        def cell(text: str) -> str:
            return text.replace('|', '\\|')

        lines = [f'**{self.caption}**', '',
                 '| ' + ' | '.join(cell(c) for c in self.columns) + ' |',
                 '|' + '---|' * len(self.columns)]
        for row in self.rows:
            cells = []
            for value, fmt in zip(row, self.formats):
                if value is None or (isinstance(value, float) and math.isnan(value)):
                    cells.append('–')
                else:
                    cells.append(cell(fmt.format(value)))
            lines.append('| ' + ' | '.join(cells) + ' |')
        return '\n'.join(lines)


@dataclass
class ExperimentResult:
    """What one experiment measured.

    Attributes:
        name: one of :data:`EXPERIMENTS`; names the files.
        title: heading.
        summary: markdown paragraph: what was run, on what, and how to read it.
        tables: the tables.
        series: plain data the plot draws (also written to the JSON file).
        records: per-pair plain data (JSON only).
        seconds: wall time.

    """

    name: str
    title: str
    summary: str
    tables: List[Table]
    series: Dict[str, Any]
    records: List[Dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0

    def markdown(self) -> str:
        """Return the result as a markdown document (heading, summary, tables)."""
        parts = [f'## {self.title}', '', self.summary, '']
        for table in self.tables:
            parts += [table.markdown(), '']
        parts.append(f'Plot: `{self.name}.png`. Wall time {self.seconds:.0f} s.')
        return '\n'.join(parts) + '\n'


def write_result(result: ExperimentResult, folder: PathLike) -> Dict[str, Path]:
    """Write ``NAME.md``, ``NAME.png`` and ``NAME.json`` into ``folder``; return the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {'md': folder / f'{result.name}.md', 'png': folder / f'{result.name}.png',
             'json': folder / f'{result.name}.json'}
    paths['md'].write_text(result.markdown())
    write_plot(result, paths['png'])
    paths['json'].write_text(json.dumps(
        {'name': result.name, 'title': result.title, 'seconds': result.seconds,
         'tables': [{'caption': t.caption, 'columns': list(t.columns),
                     'rows': [list(r) for r in t.rows]} for t in result.tables],
         'series': result.series, 'records': result.records}, indent=1, default=_plain))
    return paths


def _plain(value):
    """JSON fallback for numpy scalars and arrays."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f'{type(value).__name__} is not JSON serialisable')


def write_plot(result: ExperimentResult, path: PathLike) -> None:
    """Draw ``result.series`` with matplotlib (Agg backend) into a small PNG at ``path``."""
    try:
        import matplotlib
    except ImportError as error:
        raise RuntimeError('the experiment plots need matplotlib (pip install matplotlib)') \
            from error
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    figure = _PLOTTERS[result.name](plt, result.series)
    figure.suptitle(result.title, fontsize=10)
    figure.tight_layout()
    figure.savefig(str(path), dpi=80)
    plt.close(figure)


def _mean(values) -> float:
    """Mean of the finite values (NaN when there are none)."""
    values = np.asarray(list(values), dtype=np.float64)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float('nan')


def _clock(progress: Optional[Callable[[str], None]], message: str) -> None:
    if progress is not None:
        progress(message)


# -- 1. iteration ablation -------------------------------------------------------------------

_METRICS = (('rotation_deg', 'rotation error (deg)'),
            ('translation_direction_deg', 'translation direction error (deg)'),
            ('translation_norm_error_m', 'translation norm error (m)'),
            ('photometric', 'photometric loss'))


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
                _clock(progress, f'iterations: {model.name} PFT {"on" if fine_tune else "off"}'
                                 f' pair {index + 1}/{len(pairs)}')
            line = {'model': model.name, 'trained_iterations': model.trained_iterations,
                    'pft': fine_tune}
            for key, _ in _METRICS:
                line[key] = [_mean(r[key] for r in per_count[t]) for t in test_iterations]
            series['lines'].append(line)
            for i, t in enumerate(test_iterations):
                rows.append([model.name, model.trained_iterations, t,
                             'on' if fine_tune else 'off', len(pairs)]
                            + [line[key][i] for key, _ in _METRICS])
    epochs = pft_epochs or (models[0].config.pft.epochs if models else 0)
    summary = (f'{len(pairs)} held-out stride-1 pairs (forward direction, no forward/inverse '
               f'averaging). PFT: per pair, {epochs} Adam steps on the depth encoder with the '
               f'PFT loss on (target, source), using the test-iteration count in its objective. '
               'Errors are means over the pairs against the ground-truth relative motion.')
    table = Table('Iteration ablation (means over pairs)',
                  ['model', 'train iter', 'test iter', 'PFT', 'pairs']
                  + [label for _, label in _METRICS],
                  rows, ['{}', '{}', '{}', '{}', '{}', '{:.3f}', '{:.2f}', '{:.3f}', '{:.4f}'])
    return ExperimentResult('iterations', 'Iterations: train x test x PFT', summary, [table],
                            series, records, time.perf_counter() - start)


def _plot_iterations(plt, series):
    figure, axes = plt.subplots(1, 4, figsize=(13, 3.2))
    for line in series['lines']:
        style = '-o' if not line['pft'] else '--s'
        label = f'{line["model"]}, PFT {"on" if line["pft"] else "off"}'
        for axis, (key, title) in zip(axes, _METRICS):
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
            _clock(progress, f'frame-skip: {model.name} stride {stride}: {len(found)} pairs')
            means = {key: _mean(r[key] for r in found) for key in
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
    axes = ((_FORWARD, list(forward_offsets_m), 'm'), (_YAW, list(yaw_offsets_deg), 'deg'))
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
        _clock(progress, f'perturbation: pair {index + 1}/{len(pairs)}')
    tables, series = [], {'iterations': iterations, 'axes': []}
    for axis, offsets, unit in axes:
        rows, lines = [], []
        for offset in [None] + offsets:
            curve = np.asarray(errors[axis][offset], dtype=np.float64).mean(axis=0).tolist()
            label = 'default start (identity, raw pair)' if offset is None else \
                f'{offset:+g} {unit}'
            rows.append([label] + curve)
            lines.append({'offset': offset, 'label': label, 'mean_abs_error': curve})
        what = 'forward motion error (m)' if axis == _FORWARD else 'yaw error (deg)'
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
        _clock(progress, f'depth-scale: {model.name}: {len(pairs)} pairs')
        line = {'model': model.name, 'trained_iterations': passes, 'ratio_per_pass': [],
                'ratio_final': [], 'ratio_final_std': []}
        for k in scales:
            per_pass = np.asarray(ratios[k]).mean(axis=0).tolist() if ratios[k] else \
                [float('nan')] * passes
            final = [r[-1] for r in ratios[k]]
            line['ratio_per_pass'].append(per_pass)
            line['ratio_final'].append(_mean(final))
            line['ratio_final_std'].append(float(np.std(final)) if final else float('nan'))
            rows.append([model.name, k, len(pairs), _mean(norms[k]), per_pass[0],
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
        model = models[0]
        optimum = {k: [] for k in scales}
        for pair in reference:
            truth = true_xi(model, pair)
            exact = pair.target_depth / model.unit_m
            for k in scales:
                optimum[k].append(photometric_optimum_scale(model, pair, k * exact, truth))
        _clock(progress, 'depth-scale: photometric optimum with the exact depth')
        base = np.asarray(optimum[1.0]) if 1.0 in optimum else None
        reference_rows, values = [], []
        for k in scales:
            ratio = _mean(np.asarray(optimum[k]) / base) if base is not None else float('nan')
            values.append(ratio)
            reference_rows.append([k, ratio])
        series['reference'] = values
        tables.append(Table(f'Reference ({len(reference)} pairs): translation factor '
                            'minimising the photometric loss with the exact depth scaled by k '
                            '(relative to k = 1; ideal = k)',
                            ['k', 'photometric-optimum ratio'], reference_rows,
                            ['{:g}', '{:.3f}']))
    summary = (f'{len(pairs)} held-out stride-1 pairs; the model depth of the target is '
               'multiplied by k before the egomotion passes (no PFT, forward direction). Tight '
               'coupling predicts ratio = k after the feedback passes; a 1-pass model has no '
               'D->E coupling (ratio 1 by construction).')
    return ExperimentResult('depth-scale', 'Depth-scale response', summary, tables, series,
                            records, time.perf_counter() - start)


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
    axes = ((_FORWARD, np.linspace(-forward_range_m, forward_range_m, points), 'm'),
            (_YAW, np.linspace(-yaw_range_deg, yaw_range_deg, points), 'deg'))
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
        _clock(progress, f'loss-curves: pair {index + 1}/{len(pairs)}')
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


_PLOTTERS = {'iterations': _plot_iterations, 'frame-skip': _plot_frame_skip,
             'perturbation': _plot_perturbation, 'depth-scale': _plot_depth_scale,
             'loss-curves': _plot_loss_curves}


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
