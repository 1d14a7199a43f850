"""Track every mode over a dataset and score it: odometry, depth, error budget, baselines."""

from tcsfm_ros.evaluation.protocol.modes import EvalError


CV_LABEL = 'constant velocity (oracle start)'
#: Horizontal bands of image rows the LiDAR depth error is broken down into (the report's
#: "where the error is" table).
LIDAR_ROW_BANDS = 6


# --- one dataset -------------------------------------------------------------------------------

def track_mode(models, mode, sequence, args, limit, say):
    """Track ``sequence`` (its first ``limit`` frames; None: all) in one :class:`Mode`.

    ``args`` gives ``overrides`` (the ``--set`` items, the window and scale mode among
    them; applied before the mode's own, ``+refine``), ``device_obj`` and the ``run_log``
    the per-frame timings go to. A rendered route runs with its own camera mounting
    (:func:`mounting_overrides`).
    """
    from tcsfm_ros.evaluation.protocol.inputs import mounting_overrides
    from tcsfm_ros.evaluation.runner import track_sequence
    model = models[mode.trained]['checkpoint']
    overrides = dict(mounting_overrides(sequence))
    overrides.update(args.overrides)
    overrides.update(mode.overrides())
    count = len(sequence) if limit is None else min(limit, len(sequence))
    tracked = track_sequence(model, sequence, iterations=mode.test, pft=mode.pft,
                             overrides=overrides, device=args.device_obj, limit=count)
    timing = tracked.timing_summary()
    args.run_log.append({'mode': mode.label, 'frames': len(tracked), 'timing_ms': timing})
    say(f'    {mode.label:10s} {len(tracked):5d} frames in {tracked.wall_s:7.1f} s '
        f'({timing["total"]:.0f} ms/frame)')
    return tracked


def _run_record(tracked):
    return {'timing_ms': tracked.timing_summary(), 'frames': len(tracked),
            'wall_s': tracked.wall_s, 'scale_sources': tracked.scale_source_counts(),
            'scale_median': float(_median(tracked.scales)),
            'quality_median': float(_median(tracked.quality)),
            # rotation_sources, direction_sources, step_sources, geometry_fallbacks, ...
            **tracked.source_counts()}


def pooled_sources(runs, counts):
    """Return the source counts of every sequence's first ``counts[name]`` frames, pooled.

    ``runs`` maps a sequence name to its :class:`~tcsfm_ros.evaluation.runner.TrackedSequence`;
    the result is :func:`tcsfm_ros.core.sources.sources_summary` of all those frames (the
    median inliers over all of them) plus ``scale_sources``.
    """
    from tcsfm_ros.core.sources import count_values, sources_summary
    heads = [tracked.head(counts[name]) for name, tracked in runs.items()]
    summary = sources_summary([f for head in heads for f in head.source_frames()])
    summary['scale_sources'] = count_values(s for head in heads for s in head.scale_sources)
    return summary


def _median(values):
    import numpy as np
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else float('nan')


def error_budget(pairs, lengths):
    """Score the trajectories again with parts of their motion made exact (an error budget).

    Args:
        pairs: ``[(gt, estimate)]`` ``[N,4,4]`` ``world_T_camera`` per sequence.
        lengths: devkit segment lengths (m).

    Returns:
        ``{part: {'t_err_percent', 't_err_scale_aligned_percent', 'r_err_deg_per_100m',
        'ate_m'}}`` pooled over the sequences, for each part of
        :data:`~tcsfm_ros.evaluation.trajectory.MOTION_PARTS` taken from the ground truth.
    """
    from tcsfm_ros.evaluation.runner import evaluate_odometry, pool_odometry
    from tcsfm_ros.evaluation.trajectory import MOTION_PARTS, substitute_motion
    out = {}
    for part in MOTION_PARTS:
        pooled = pool_odometry([evaluate_odometry(gt, substitute_motion(gt, est, part), lengths)
                                for gt, est in pairs])
        out[part] = {'t_err_percent': pooled['none'].t_err_percent,
                     't_err_scale_aligned_percent': pooled['scale'].t_err_percent,
                     'r_err_deg_per_100m': pooled['none'].r_err_deg_per_100m,
                     'ate_m': pooled['none'].ate_m}
    return out


def evaluate_trajectories(name, sequences, gt_depths, models, modes, args, say):
    """Track and score one dataset (a list of sequences with poses) in every mode.

    Args:
        name: dataset name for the report.
        sequences: ``[(sequence name, FrameSource with poses)]``.
        gt_depths: ``{sequence name: callable(count) -> list of GT depth maps}`` or None.
        models, modes, args: see :func:`~tcsfm_ros.evaluation.protocol.command.run` (``args``
            gives ``pft_frames``, ``max_segment_m``, ``max_depth``, ``baselines`` and what
            :func:`track_mode` reads).
        say: progress printer.

    Returns:
        ``{'full': evaluation set, 'subset': evaluation set or None, 'lengths_m': ...}`` where an
        evaluation set is ``{'frames': {seq: n}, 'rows': {label: {'pooled': ..., 'per_sequence':
        ..., 'depth': ..., 'runs': ...}}}``.
    """
    from tcsfm_ros.evaluation import baselines
    from tcsfm_ros.evaluation.runner import constant_depth_floor, pool_depth
    from tcsfm_ros.evaluation.trajectory import path_distances
    sets, pft_limit = _evaluation_sets(sequences, modes, args)
    for mode in modes:
        limit = pft_limit if mode.pft else None
        targets = ['subset'] if (mode.pft and 'subset' in sets) else list(sets)
        poses, depths, runs, trackeds = {}, {}, {}, {}
        for seq_name, seq in sequences:
            say(f'  [{name} {seq_name}]')
            tracked = track_mode(models, mode, seq, args, limit, say)
            poses[seq_name] = tracked.world_T_camera
            depths[seq_name] = tracked.depth
            runs[seq_name] = _run_record(tracked)
            trackeds[seq_name] = tracked
        for key in targets:
            row = _score(sequences, gt_depths, args, sets[key], poses, depths, runs,
                         budget=key == 'full')
            row['sources'] = pooled_sources(trackeds, sets[key]['frames'])
            sets[key]['rows'][mode.label] = row
    if args.baselines:
        zero = {n: baselines.zero_motion(len(seq)) for n, seq in sequences}
        for entry in sets.values():
            entry['rows']['zero motion'] = _score(sequences, gt_depths, args, entry, zero)
            # Constant velocity from the GT motion of the first pair of *these* frames.
            cv = {n: baselines.constant_velocity(entry['frames'][n],
                                                 baselines.first_pair_motion(seq.poses))
                  for n, seq in sequences}
            entry['rows'][CV_LABEL] = _score(sequences, gt_depths, args, entry, cv)
    if gt_depths is not None:
        for entry in sets.values():
            floors = [constant_depth_floor(gt_depths[n](entry['frames'][n]),
                                           max_depth=args.max_depth) for n, _ in sequences]
            entry['depth_floor'] = pool_depth(floors).as_dict()
    out = {'sequences': [n for n, _ in sequences],
           'path_length_m': {n: float(path_distances(seq.poses)[-1]) for n, seq in sequences},
           **sets}
    return out


def _evaluation_sets(sequences, modes, args):
    """Return ``({'full': set[, 'subset': set]}, pft_limit)``: the frame counts scored.

    The subset (the first ``args.pft_frames`` frames of every sequence) exists when a ``+pft``
    mode runs and the limit is shorter than a sequence; each set carries its segment lengths.
    """
    from tcsfm_ros.evaluation.runner import segment_lengths
    from tcsfm_ros.evaluation.trajectory import path_distances

    def lengths_for(counts):
        shortest = min(float(path_distances(seq.poses[:counts[n]])[-1]) for n, seq in sequences)
        return segment_lengths(shortest, args.max_segment_m)

    full_counts = {n: len(seq) for n, seq in sequences}
    pft_limit = args.pft_frames if args.pft_frames else None
    subset_counts = None
    if pft_limit is not None and any(m.pft for m in modes) and any(
            pft_limit < c for c in full_counts.values()):
        subset_counts = {n: min(pft_limit, c) for n, c in full_counts.items()}
    sets = {'full': {'frames': full_counts, 'rows': {}}}
    if subset_counts is not None:
        sets['subset'] = {'frames': subset_counts, 'rows': {}}
    for entry in sets.values():
        entry['lengths_m'] = list(lengths_for(entry['frames']))
    return sets, pft_limit


def _score(sequences, gt_depths, args, entry, trajectories, depths=None, run=None,
           budget=False):
    """Return the row of one method on one evaluation set: pooled, per sequence, depth, budget."""
    from tcsfm_ros.evaluation.runner import (evaluate_depth_maps, evaluate_odometry, pool_depth,
                                             pool_odometry, yaw_rate_gain)
    counts, lengths = entry['frames'], entry['lengths_m']
    per_sequence, odometry = {}, []
    for seq_name, seq in sequences:
        gt = seq.poses[:counts[seq_name]]
        result = evaluate_odometry(gt, trajectories[seq_name][:counts[seq_name]], lengths)
        odometry.append(result)
        per_sequence[seq_name] = {a: m.as_dict() for a, m in result.items()}
    row = {'pooled': {a: m.as_dict() for a, m in pool_odometry(odometry).items()},
           'per_sequence': per_sequence,
           'yaw_rate': yaw_rate_gain(
               [seq.poses[:counts[n]] for n, seq in sequences],
               [trajectories[n][:counts[n]] for n, _ in sequences])}
    if depths is not None and gt_depths is not None:
        parts = {}
        for seq_name, _ in sequences:
            gts = gt_depths[seq_name](counts[seq_name])
            parts[seq_name] = evaluate_depth_maps(
                gts, depths[seq_name][:counts[seq_name]], crop=None,
                max_depth=args.max_depth)
        row['depth'] = {a: pool_depth([p[a] for p in parts.values()]).as_dict()
                        for a in ('none', 'median')}
        row['depth_per_sequence'] = {s: {a: m.as_dict() for a, m in p.items()}
                                     for s, p in parts.items()}
    if run is not None:
        row['runs'] = run
    if budget:
        row['error_budget'] = error_budget(
            [(seq.poses[:counts[n]], trajectories[n][:counts[n]]) for n, seq in sequences],
            lengths)
    return row


def evaluate_lidar(drive, models, modes, args, say):
    """Track the LiDAR frames as one sequence in every mode and score the depth (Garg crop)."""
    from tcsfm_ros.evaluation.runner import (constant_depth_floor, depth_maps_by_row_band,
                                             evaluate_depth_maps)
    gts = [drive.depth(i) for i in range(len(drive))]
    if any(g is None for g in gts):
        raise EvalError(f'{drive}: a frame has no LiDAR depth PNG')
    pft_limit = args.pft_frames if args.pft_frames else None
    full = len(drive)
    subset = min(pft_limit, full) if (pft_limit and any(m.pft for m in modes)
                                      and pft_limit < full) else None
    sets = {'full': {'frames': full, 'rows': {}}}
    if subset is not None:
        sets['subset'] = {'frames': subset, 'rows': {}}
    for mode in modes:
        say(f'  [lidar {drive.drive_dir.name}]')
        tracked = track_mode(models, mode, drive, args, pft_limit if mode.pft else None, say)
        targets = ['subset'] if (mode.pft and subset is not None) else list(sets)
        for key in targets:
            count = sets[key]['frames']
            result = evaluate_depth_maps(gts[:count], tracked.depth[:count], crop='garg',
                                         max_depth=args.max_depth)
            # Also scored like the data README's floor (no crop, 80 m), to compare like for like.
            whole = evaluate_depth_maps(gts[:count], tracked.depth[:count], crop=None,
                                        max_depth=80.0)
            by_row = depth_maps_by_row_band(gts[:count], tracked.depth[:count],
                                            bands=LIDAR_ROW_BANDS, max_depth=80.0)
            sets[key]['rows'][mode.label] = {
                'depth': {a: m.as_dict() for a, m in result.items()},
                'depth_no_crop_80m': {a: m.as_dict() for a, m in whole.items()},
                'depth_no_crop_80m_by_row': by_row.as_dict(),
                'runs': _run_record(tracked.head(count))}
    for entry in sets.values():
        entry['depth_floor'] = constant_depth_floor(gts[:entry['frames']], crop='garg',
                                                    max_depth=args.max_depth).as_dict()
    # The data README's sanity figure: no crop, 80 m cap, all frames.
    reference = constant_depth_floor(gts, crop=None, max_depth=80.0)
    reference_by_row = depth_maps_by_row_band(gts, None, bands=LIDAR_ROW_BANDS, max_depth=80.0)
    return {'drive': str(drive.drive_dir), 'frames': full,
            'image_size': [drive.intrinsics.height, drive.intrinsics.width],
            'floor_no_crop_80m': reference.as_dict(),
            'floor_no_crop_80m_by_row': reference_by_row.as_dict(), **sets}
