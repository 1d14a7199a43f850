"""The markdown tables of ``tcsfm eval``'s report (``eval.md``)."""

import math


# --- the report --------------------------------------------------------------------------------

def fmt(value, digits=2):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '–'
    return f'{value:.{digits}f}'


def odometry_table(entry, depth_columns):
    head = ('| method | t_err % raw | t_err % scale-aligned | r_err °/100 m | yaw-rate gain | '
            'ATE m raw | ATE m scale-aligned | ATE m Sim(3) | scale factor |')
    rule = '|---|---|---|---|---|---|---|---|---|'
    if depth_columns:
        head += ' Abs Rel metric | δ<1.25 metric | Abs Rel median-scaled | ' \
                'δ<1.25 median-scaled |'
        rule += '---|---|---|---|'
    lines = [head, rule]
    for label, row in entry['rows'].items():
        raw, aligned = row['pooled']['none'], row['pooled']['scale']
        scale = fmt(aligned['scale'], 3) if aligned['scale_defined'] else 'undefined'
        gain = row.get('yaw_rate', {}).get('gain')
        cells = [label, fmt(raw['t_err_percent']), fmt(aligned['t_err_percent']),
                 fmt(raw['r_err_deg_per_100m']), fmt(gain, 3), fmt(raw['ate_m']),
                 fmt(aligned['ate_m']), fmt(raw.get('ate_sim3_m')), scale]
        if depth_columns:
            depth = row.get('depth')
            if depth:
                cells += [fmt(depth['none']['abs_rel'], 3), fmt(depth['none']['a1'], 3),
                          fmt(depth['median']['abs_rel'], 3), fmt(depth['median']['a1'], 3)]
            else:
                cells += ['–'] * 4
        lines.append('| ' + ' | '.join(cells) + ' |')
    floor = entry.get('depth_floor')
    if depth_columns and floor:
        cells = ['constant depth, median-scaled (floor)'] + ['–'] * 8 + [
            '–', '–', fmt(floor['abs_rel'], 3), fmt(floor['a1'], 3)]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return lines


BUDGET_COLUMNS = (('rotation', 'exact rotations'), ('step_length', 'exact step lengths'),
                  ('rotation+step_length', 'exact rotations and step lengths'))


def budget_table(entry):
    rows = [(label, row['error_budget']) for label, row in entry['rows'].items()
            if 'error_budget' in row]
    if not rows:
        return []
    head = '| method | as estimated | ' + ' | '.join(c for _, c in BUDGET_COLUMNS) + ' |'
    lines = [head, '|' + '---|' * (2 + len(BUDGET_COLUMNS))]
    for label, budget in rows:
        raw = entry['rows'][label]['pooled']['none']
        cells = [f'{fmt(raw["t_err_percent"])} / {fmt(raw["r_err_deg_per_100m"])}']
        cells += [f'{fmt(budget[p]["t_err_percent"])} / {fmt(budget[p]["r_err_deg_per_100m"])}'
                  for p, _ in BUDGET_COLUMNS]
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    return lines


def _counts(counts):
    return ', '.join(f'{name} {count}' for name, count in counts.items()) or '–'


def sources_table(entry):
    """Where each mode's motion came from: frames per source and fallback, all sequences.

    Rows of the tracked modes (baselines have no sources); the yaw-rate gain repeated beside
    the rotation sources.
    """
    rows = [(label, row) for label, row in entry['rows'].items() if 'sources' in row]
    if not rows:
        return []
    lines = ['| method | rotation | translation direction | step length | geometry fallbacks '
             '| median inliers | yaw-rate gain |', '|---|---|---|---|---|---|---|']
    for label, row in rows:
        sources = row['sources']
        median = sources.get('geometry_inliers_median')
        cells = [label, _counts(sources['rotation_sources']),
                 _counts(sources['direction_sources']), _counts(sources['step_sources']),
                 _counts(sources['geometry_fallbacks']),
                 '–' if median is None else f'{median:g} ({sources["geometry_frames"]} frames)',
                 fmt(row.get('yaw_rate', {}).get('gain'), 3)]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return lines


def per_sequence_table(entry):
    sequences = list(next(iter(entry['rows'].values()))['per_sequence'])
    head = '| method | ' + ' | '.join(f'{s}: t_err % raw / scale-aligned, ATE m raw / '
                                      'scale-aligned / Sim(3)' for s in sequences) + ' |'
    lines = [head, '|---|' + '---|' * len(sequences)]
    for label, row in entry['rows'].items():
        cells = [label]
        for seq in sequences:
            raw, aligned = row['per_sequence'][seq]['none'], row['per_sequence'][seq]['scale']
            cells.append(f'{fmt(raw["t_err_percent"])} / {fmt(aligned["t_err_percent"])}, '
                         f'{fmt(raw["ate_m"])} / {fmt(aligned["ate_m"])} / '
                         f'{fmt(raw.get("ate_sim3_m"))}')
        lines.append('| ' + ' | '.join(cells) + ' |')
    return lines


def lidar_table(entry):
    lines = ['| method | depth | Abs Rel | Sq Rel | RMSE m | RMSE log | δ<1.25 | δ<1.25² | '
             'δ<1.25³ |', '|---|---|---|---|---|---|---|---|---|']
    for label, row in entry['rows'].items():
        for alignment, name in (('none', 'metric (camera height)'),
                                ('median', 'median-scaled')):
            m = row['depth'][alignment]
            lines.append(f'| {label} | {name} | {fmt(m["abs_rel"], 3)} | '
                         f'{fmt(m["sq_rel"], 3)} | {fmt(m["rmse"], 3)} | '
                         f'{fmt(m["rmse_log"], 3)} | {fmt(m["a1"], 3)} | '
                         f'{fmt(m["a2"], 3)} | {fmt(m["a3"], 3)} |')
    m = entry['depth_floor']
    lines.append(f'| constant depth (floor) | median-scaled | {fmt(m["abs_rel"], 3)} | '
                 f'{fmt(m["sq_rel"], 3)} | {fmt(m["rmse"], 3)} | {fmt(m["rmse_log"], 3)} '
                 f'| {fmt(m["a1"], 3)} | {fmt(m["a2"], 3)} | {fmt(m["a3"], 3)} |')
    return lines


def row_band_table(rows, floor):
    """Where the error is: the no-crop figures of every method in horizontal image bands."""
    lines = ['Where the error is (same scoring, every LiDAR point of a band of image rows '
             'pooled; mean log(pred/gt) > 0: too far, < 0: too near, after the median '
             'scaling of each image):', '',
             '| rows (top to bottom) | LiDAR points | floor Abs Rel | '
             + ' | '.join(f'{label} Abs Rel / mean log(pred/gt)' for label in rows) + ' |',
             '|---|---|---|' + '---|' * len(rows)]
    edges = floor['row_edges']
    for k, count in enumerate(floor['pixels']):
        cells = [f'{100 * edges[k]:.0f}–{100 * edges[k + 1]:.0f} %', str(count),
                 fmt(floor['abs_rel'][k], 3)]
        for row in rows.values():
            band = row['depth_no_crop_80m_by_row']
            cells.append(f'{fmt(band["abs_rel"][k], 3)} / {fmt(band["mean_log_ratio"][k], 2)}')
        lines.append('| ' + ' | '.join(cells) + ' |')
    return lines


def lengths_text(lengths, longest_m=None):
    values = [f'{x:g}' for x in lengths]
    devkit = all(x >= 100 for x in lengths)
    text = ', '.join(values) + ' m'
    if not lengths:
        return 'none fit (no t_err / r_err)'
    if not devkit:
        return text + (' (short segments: no devkit length of 100 m or more fits; not the KITTI '
                       'benchmark)')
    limit = '' if longest_m is None else f' and at most {longest_m:g} m (--max-segment-m)'
    return text + f' (the devkit lengths shorter than the shortest sequence{limit})'


def subset_text(entry):
    counts = entry['frames']
    if isinstance(counts, dict):
        return ', '.join(f'{s}: {c}' for s, c in counts.items())
    return str(counts)


def load_text(load):
    if not load or load.get('start') is None:
        return ''
    return (f' 1-minute load average {load["start"]:.1f} at the start, {load["end"]:.1f} at '
            'the end: with other jobs running, timings of different modes are not comparable.')


def timing_table(timing, settings):
    """Return the timing section: ms per frame of every mode, per stage and in total."""
    lines = ['## Timing', '', f'ms per frame on `{settings["device"]}` with '
             f'{settings["threads"]} torch thread(s) ({settings["machine"]}); mean over the '
             'frames of every run of the mode.' + load_text(settings.get('load_average')),
             '',
             '| mode | frames | depth | egomotion | PFT | refine | scale | total | wall (incl. '
             'image loading) |', '|---|---|---|---|---|---|---|---|---|']
    for label, stages in timing.items():
        lines.append(f'| {label} | {stages["frames"]} | {fmt(stages.get("depth"), 1)} | '
                     f'{fmt(stages.get("egomotion"), 1)} | {fmt(stages.get("pft"), 1)} | '
                     f'{fmt(stages.get("refine"), 1)} | {fmt(stages.get("scale"), 1)} | '
                     f'{fmt(stages.get("total"), 1)} | '
                     f'{fmt(stages.get("wall_ms_per_frame"), 1)} |')
    return lines
