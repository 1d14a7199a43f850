"""``tcsfm eval``'s report: ``eval.md`` from the result dictionary."""

from pathlib import Path

from tcsfm_ros.evaluation.protocol.scoring import CV_LABEL
from tcsfm_ros.evaluation.protocol.tables import (budget_table, fmt, lengths_text, lidar_table,
                                                  odometry_table, per_sequence_table,
                                                  row_band_table, sources_table, subset_text,
                                                  timing_table)


def write_report(result, out: Path):
    """Write ``out/eval.md`` from the result dictionary of ``tcsfm eval``'s run."""
    lines = _header(result)
    settings = result['settings']
    if 'heldout' in result:
        data = result['heldout']
        lengths = ', '.join(f'{s} {v:.0f} m' for s, v in data['path_length_m'].items())
        lines += _dataset_section(
            result, f'Held-out synthetic routes (seeds {", ".join(data["sequences"])}; '
            f'{lengths}; config hash `{data["config_hash"][:16]}…`)', data, True,
            'Depth against the exact rendered depth, whole image, GT in (1e-3, '
            f'{settings["max_depth_m"]:g}) m (the sky, at the 80 m cap, excluded).')
    if 'kitti' in result:
        data = result['kitti']
        lengths = ', '.join(f'{s} {v:.1f} m' for s, v in data['path_length_m'].items())
        lines += _dataset_section(
            result, f'KITTI odometry (sequences {", ".join(data["sequences"])}; '
            f'{subset_text(data["full"])} frames; grey camera 0 replicated to RGB: out of '
            f'distribution for a colour model; {lengths})', data, False, '')
    if 'lidar' in result:
        lines += _lidar_section(result['lidar'])
    lines += timing_table(result['timing'], settings)
    lines += ['', f'Whole command: {result["wall_s"]:.0f} s.', '']
    (out / 'eval.md').write_text('\n'.join(lines))


def _header(result):
    """Return the report's opening: the command, the models, the settings and how to read it."""
    lines = ['# tcsfm eval', '', f'Command: `{result["command"]}`', '']
    models = result['models']
    lines += ['Models:', '']
    for trained, info in sorted(models.items()):
        lines.append(f'- trained with {trained} iteration(s): `{info["path"]}` (step '
                     f'{info["step"]}/{info["total_steps"]}, validation loss '
                     f'{fmt(info["val_loss"], 4)}, input {info["image_size"][0]}x'
                     f'{info["image_size"][1]}, sha256 `{info["sha256"][:16]}…`)')
    settings = result['settings']
    lines += ['', f'Settings: window `{settings["window"]}`, scale source '
              f'`{settings["scale_source"]}` (camera height {settings["camera_height_m"]} m), '
              f'device `{settings["device"]}`, {settings["threads"]} torch thread(s), '
              f'overrides {settings["overrides"] or "none"}. Modes: TRAINED/TEST iterations; '
              "+PFT: per-frame test-time fine-tuning (the paper's settings: "
              f'{settings["pft"]}).' + _refine_text(result), '',
              '**Alignments.** *raw*: none — the metric scale the tracker recovered from the '
              'camera height; *scale-aligned*: one least-squares factor for the whole '
              "trajectory (the paper's protocol), applied to the estimate's translations; "
              "r_err does not depend on it. t_err / r_err: the KITTI devkit's segment errors "
              '(segments start every 10 frames; pooled over all segments of all sequences); '
              'ATE: RMSE of the position errors over all frames (each sequence aligned on its '
              'own). Yaw-rate gain: the slope of a least-squares line through (true, estimated) '
              'yaw between consecutive frames, all sequences pooled: below 1, turns are '
              'under-rotated; – on straight routes. Depth: Eigen metrics; *metric* is the '
              'depth as output (camera-height scale), *median-scaled* is per-image median '
              'scaling; predictions clipped to '
              f'[1e-3, {settings["max_depth_m"]:g}] m.', '',
              f'Baselines: zero motion; {CV_LABEL}: the ground-truth motion of the first frame '
              'pair repeated, an oracle start. The constant-depth row is the floor: one '
              'constant depth per image, median-scaled.', '']
    return lines


def _refine_text(result):
    """Return what ``+refine`` means, when a mode of the run has it."""
    if not any(label.endswith('+refine') for label in result['modes']):
        return ''
    return (' +refine: the photometric pose refinement after the passes (and after PFT), '
            '`egomotion.refine: photometric`; it does not change the depth.')


def _dataset_section(result, title, data, depth_columns, depth_note):
    """Return the section of one trajectory dataset: all frames, the PFT subset, budgets."""
    settings = result['settings']
    pft_modes = [m for m in result['modes'] if '+PFT' in m]
    longest = settings['max_segment_m']
    section = [f'## {title}', '']
    for key, caption in (('full', 'all frames'), ('subset', 'PFT subset')):
        entry = data.get(key)
        if entry is None or not entry['rows']:
            continue  # e.g. only +PFT modes: no method ran on all frames
        if key == 'full':
            section.append(f'**{caption}** ({subset_text(entry)} frames); segment lengths '
                           f'{lengths_text(entry["lengths_m"], longest)}.'
                           + (f' {depth_note}' if depth_columns else ''))
        else:
            section.append(f'**{caption}: the first {settings["pft_frames"]} frames of '
                           f'each sequence** ({subset_text(entry)} frames) — '
                           f'{", ".join(pft_modes)} ran on these only; every other row is '
                           "the same runs' first frames" + (
                               ' (the causal tracker gives the same poses on them)'
                               if settings['window'] == 'causal' else '')
                           + '. Segment lengths '
                           + lengths_text(entry['lengths_m'], longest) + '.')
        section += [''] + odometry_table(entry, depth_columns) + ['']
        if len(data['sequences']) > 1:
            section += ['Per sequence:', ''] + per_sequence_table(entry) + ['']
        sources = sources_table(entry)
        if sources:
            section += ['Motion sources: frames per source of the rotation, the translation '
                        'direction and the step length, and per reason the geometric stage '
                        'fell back (`geometry.*`; all sequences pooled; median inliers over '
                        'the frames that estimated an essential matrix).', ''] + sources + ['']
        budget = budget_table(entry)  # only the full set's rows carry a budget
        if budget:
            section += ['Error budget: t_err % raw / r_err °/100 m of the same runs with '
                        'part of every frame-to-frame motion taken from the ground truth '
                        '(the rest as estimated, re-chained); what a column removes is '
                        "that part's share of the error.", ''] + budget + ['']
    return section


def _lidar_section(data):
    """Return the section of the LiDAR depth frames: Garg crop, no crop, by band of rows."""
    lines = []
    lines += [f'## Depth on KITTI raw LiDAR frames ({data["frames"]} frames, '
              f'{data["image_size"][1]}x{data["image_size"][0]}, camera 2)', '',
              'Garg crop, GT in (1e-3, 80) m, single-scan projected LiDAR; predictions '
              'resized to the GT size (bilinear on the disparity).', '']
    for key in ('full', 'subset'):
        entry = data.get(key)
        if entry is None:
            continue
        if key == 'subset':
            lines += [f'**PFT subset: the first {entry["frames"]} frames.**', '']
        lines += lidar_table(entry) + ['']
    floor = data['floor_no_crop_80m']
    lines += [f"Constant-depth floor without the crop (the data README's sanity figure, "
              f'0.403): Abs Rel {floor["abs_rel"]:.5f}.', '']
    rows = data['full']['rows']
    if rows:
        lines += ['Without the crop (whole image, GT in (1e-3, 80) m, all frames), '
                  'median-scaled Abs Rel / δ<1.25 against that floor:', '',
                  '| method | Abs Rel | δ<1.25 | beats the floor |', '|---|---|---|---|']
        for label, row in rows.items():
            median = row['depth_no_crop_80m']['median']
            lines.append(f'| {label} | {median["abs_rel"]:.3f} | {median["a1"]:.3f} | '
                         f'{"yes" if median["abs_rel"] < floor["abs_rel"] else "no"} |')
        lines += [''] + row_band_table(rows, data['floor_no_crop_80m_by_row']) + ['']
    return lines
