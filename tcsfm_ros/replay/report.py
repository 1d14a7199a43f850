"""``report.md`` of a replay (and of ``tcsfm demo``): the metrics for people."""

import math
from pathlib import Path
from typing import Any, Dict, List

from tcsfm_ros.replay.settings import OUTPUT_FILES


def _fmt(value, digits=4):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return 'n/a'
    return f'{value:.{digits}g}' if isinstance(value, float) else str(value)


def _accuracy_lines(metrics: Dict[str, Any]) -> List[str]:
    """Return the ``## Accuracy`` section (none without ground truth)."""
    truth = metrics.get('ground_truth')
    lines = [f'Ground truth chosen: {note}.' for note in metrics.get('ground_truth_notes', [])]
    if lines:
        lines.append('')
    if not truth:
        return lines
    lines = ['## Accuracy', ''] + lines + [
        f'Ground truth: {truth["source"]}, pose of the {truth["frame"]}; '
        f'{truth["frames_evaluated"]} frames evaluated.']
    if 'evaluation' not in metrics:
        return lines + ['', truth.get('note', ''), '']
    lines += [
        f'Both trajectories are base_link poses relative to the first evaluated frame '
        f'(GT through the base->camera extrinsic); GT path '
        f'{_fmt(truth["path_length_m"], 4)} m, segment lengths '
        f'{truth["segment_lengths_m"] or "none fit"} m (KITTI devkit, every 10 frames).',
        '', '| alignment | ATE (m) | t_err (%) | r_err (deg/100 m) | RPE (m/frame) | '
        'scale applied |', '|---|---|---|---|---|---|']
    for name, entry in metrics['evaluation'].items():
        if 'error' in entry:
            lines.append(f'| {name} | {entry["error"]} | | | | |')
            continue
        lines.append(f'| {name} | {_fmt(entry["ate_m"])} | {_fmt(entry["t_err_percent"])} | '
                     f'{_fmt(entry["r_err_deg_per_100m"])} | {_fmt(entry["rpe_trans_m"])} | '
                     f'{_fmt(entry["scale"])} |')
    return lines + ['', '`raw`: no alignment (metric scale as published); `scale`: one '
                    'least-squares scale (KITTI mono protocol); `sim3`: Umeyama Sim(3).', '']


def _counts(counts: Dict[str, int]) -> str:
    return ', '.join(f'{name} {count}' for name, count in counts.items()) or 'none'


def _sources_lines(metrics: Dict[str, Any]) -> List[str]:
    """Return the ``## Motion sources`` section (none where the records have no sources)."""
    if not metrics.get('rotation_sources'):
        return []
    geometry = metrics.get('config', {}).get('geometry', {})
    lines = ['## Motion sources', '',
             "The source of each tracked frame's scale, rotation, translation direction and "
             f'step length (`geometry.mode: {geometry.get("mode", "?")}`, `geometry.step: '
             f'{geometry.get("step", "?")}`), and why the geometric stage fell back.', '',
             '| part | tracked frames per source |', '|---|---|']
    for label, key in (('scale', 'scale_sources'), ('rotation', 'rotation_sources'),
                       ('translation direction', 'direction_sources'),
                       ('step length', 'step_sources'),
                       ('geometry fallbacks', 'geometry_fallbacks')):
        lines.append(f'| {label} | {_counts(metrics.get(key, {}))} |')
    median = metrics.get('geometry_inliers_median')
    if median is not None:
        lines += ['', f'Essential-matrix inliers: median {_fmt(median, 4)} over the '
                  f'{metrics["geometry_frames"]} frames that estimated one.']
    return lines + ['']


def report_text(metrics: Dict[str, Any], previews: int, title: str, out: Path) -> str:
    """Return ``report.md`` for ``metrics`` (``metrics.json``'s content) of the folder ``out``."""
    lines = [f'# {title}', '',
             f'Bag `{metrics["bag"]}`, topic `{metrics["image_topic"]}`, model '
             f'`{metrics["model"]}`, device `{metrics["device"]}`.', '',
             f'**{metrics["tracked"]} of {metrics["frames"]} frames tracked**, '
             f'{len(metrics["gaps"])} gap(s), {len(metrics["restarts"])} restart(s); '
             f'{_fmt(metrics["fps"], 3)} frames/s over {_fmt(metrics["wall_s"], 3)} s.', '']
    if metrics['gaps']:
        lines += ['| frame | stamp (ns) | reason |', '|---|---|---|']
        lines += [f'| {g["index"]} | {g["stamp_ns"]} | {g["reason"]} |'
                  for g in metrics['gaps'][:50]]
        if len(metrics['gaps']) > 50:
            lines.append(f'| ... | | {len(metrics["gaps"]) - 50} more in metrics.json |')
        lines.append('')
    for entry in metrics.get('camera_info_rejected', []):
        kept = entry['previous_camera_kept']
        lines += [f'CameraInfo rejected from frame {entry["first_index"]} on ({entry["frames"]} '
                  f'frame(s); the previous camera kept for {kept}, the other '
                  f'{entry["frames"] - kept} are gaps): {entry["reason"]}', '']
    if metrics['restarts']:
        lines += ['Restarts (pose re-anchored, continuous): ' + ', '.join(
            f'frame {r["index"]} ({r["reason"]})' for r in metrics['restarts']), '']
    lines += _accuracy_lines(metrics)
    lines += _sources_lines(metrics)
    lines += ['## Timings (ms per frame)', '', '| stage | mean | median | max |',
              '|---|---|---|---|']
    for stage, s in metrics['timings_ms'].items():
        lines.append(f'| {stage} | {_fmt(s["mean"], 3)} | {_fmt(s["median"], 3)} | '
                     f'{_fmt(s["max"], 3)} |')
    lines += ['', '## Files', '']
    lines += [f'* `{name}`: {what}' for name, what in OUTPUT_FILES.items()
              if (out / name.rstrip('/')).exists() or name in ('metrics.json', 'report.md')]
    lines += ['', f'Output bag topics: {metrics["output_bag"]["topics"]}; '
              f'{previews} depth preview(s).', '']
    return '\n'.join(lines)
