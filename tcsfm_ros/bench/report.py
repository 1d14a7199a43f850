"""The report of ``tcsfm bench``: verdicts against the targets and the markdown tables.

Every target is a ratio of two figures of the same run (the machine's load cancels as far as
it can); each verdict says by how much it is met or missed.
"""

import math
from typing import Dict, List, Sequence

from tcsfm_ros.bench.backends import backend_tables, fastest_exact
from tcsfm_ros.bench.contention import contention_tables
from tcsfm_ros.bench.geometry import geometry_tables
from tcsfm_ros.bench.speed import PAPER_MS, PASSES
from tcsfm_ros.bench.timing import KITTI_SIZE

#: The targets the verdicts compare with (ratios; the GPU one in ms).
TARGETS = {'model_flop_rate_fraction_min': 0.5, 'four_over_one_max': 1.4,
           'node_overhead_fraction_max': 0.05, 'gpu_depth_plus_four_pass_ms_max': 5.0,
           'refine_fraction_of_tracker_max': 0.3, 'backend_speedup_min': 1.5,
           'backend_flop_rate_fraction_min': 0.7, 'contention_slowdown_max': 2.5,
           'contention_trajectory_difference_m_max': 1e-6}


def _section_lines(section, tables) -> List[str]:
    """Return ``tables(section)``, or the one line saying why the section was not run.

    A section that was skipped is ``{'skipped': why}`` (every section's runner says so).
    """
    if 'skipped' in section:
        return [f'Not run: {section["skipped"]}']
    return tables(section)


def _accuracy_tables(accuracy) -> List[str]:
    lines = [f'Model `{accuracy["model"]}` ({accuracy["model_config"]}); '
             f'{accuracy["protocol"]}. Scale: {accuracy["scale"]}. PFT: '
             f'{accuracy["pft"]["epochs"]} epochs per frame on the first '
             f'{accuracy["pft"]["frames"]} frames. Held-out set hash '
             f'`{accuracy["heldout_config_hash"][:12]}`.', '']
    for name, rows in accuracy['sequences'].items():
        lengths = next(iter(rows.values()))['none']['lengths_m']
        lines += [f'### {name}', '', f'Segment lengths {lengths} m.', '',
                  '| method | frames | t_err % | r_err deg/100 m | ATE m | t_err % (scaled) | '
                  'ATE m (scaled) | scale factor | s |', '|---|---|---|---|---|---|---|---|---|']
        for method, row in rows.items():
            raw, scaled = row['none'], row['scale']
            lines.append(f'| {method} | {row["frames"]} | {_num(raw["t_err_percent"])} | '
                         f'{_num(raw["r_err_deg_per_100m"])} | {_num(raw["ate_m"])} | '
                         f'{_num(scaled["t_err_percent"])} | {_num(scaled["ate_m"])} | '
                         f'{_num(scaled["scale"])} | {row["seconds"]:.1f} |')
        lines.append('')
    return lines


def _num(value, digits=3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return 'n/a'
    return f'{value:.{digits}f}'


# -- verdicts and the report ------------------------------------------------------------------
def verdicts(results: Dict[str, object]) -> List[Dict[str, object]]:
    """Compare every measured ratio with its target; each verdict says by how much."""
    rows = []
    speed = results.get('speed')
    if speed:
        for run in speed['runs']:
            d, label = run['derived'], run['label']
            rate = d['throughput']['4']['fraction_of_reference']
            rows.append(_verdict(f'model FLOP rate / {d["reference"]} ({label}, depth + 4 '
                                 f'passes)', rate, TARGETS['model_flop_rate_fraction_min'],
                                 higher_is_better=True))
            rows.append(_verdict(f'4-pass / 1-pass depth + egomotion cost ({label})',
                                 d['four_over_one_depth_plus_egomotion'],
                                 TARGETS['four_over_one_max'], higher_is_better=False))
            rows.append({'what': f'PFT epoch / 4-pass forward ({label})',
                         'value': d['pft_epoch_over_four_pass_forward'],
                         'target': f'paper {PAPER_MS["pft_epoch"]:g}/{PAPER_MS["four_pass"]:g}'
                                   f' = {d["paper_pft_epoch_over_four_pass"]:.3f}',
                         'met': None, 'by': 'reported next to the paper (no target)'})
            refine = run.get('refine_per_frame_4_pass') or {}
            if 'extra_fraction_of_tracker' in refine:
                rows.append(_verdict(f'pose refinement / tracker time per frame ({label})',
                                     refine_fraction(refine),
                                     TARGETS['refine_fraction_of_tracker_max'],
                                     higher_is_better=False))
        if speed['device'].startswith('CPU'):
            rows.append({'what': 'GPU: depth + 4 passes at 192x640 <= 5 ms', 'value': None,
                         'target': TARGETS['gpu_depth_plus_four_pass_ms_max'], 'met': None,
                         'by': 'not measured in this run (no GPU); see benchmarks/gpu.sh'})
        else:
            full = speed['runs'][0]
            ms = full['stages']['depth_plus_egomotion_fwd_inv']['4']['median_ms']
            rows.append(_verdict(f'{speed["device"]}: depth + 4 passes at 192x640 (ms)', ms,
                                 TARGETS['gpu_depth_plus_four_pass_ms_max'],
                                 higher_is_better=False))
    rows += _backend_verdicts(results.get('backends'), results.get('contention'))
    node = results.get('node')
    if node and 'skipped' not in node:
        for label, result in node.items():
            for mode, figures in result['modes'].items():
                if 'overhead_fraction_of_tracker' in figures:
                    rows.append(_verdict(f'node overhead / tracker time ({label}, {mode})',
                                         figures['overhead_fraction_of_tracker'],
                                         TARGETS['node_overhead_fraction_max'],
                                         higher_is_better=False))
    return rows


def _backend_verdicts(backends, contention) -> List[Dict[str, object]]:
    """Return the verdicts of the backends (the fastest one) and contention sections."""
    rows = []
    if backends and 'skipped' not in backends:
        for run in backends['runs']:
            best = run['backends'][fastest_exact(run)]
            name = f'fastest exact backend ({fastest_exact(run)}, {run["label"]})'
            rows.append(_verdict(f'{name}: speed-up over torch', best['speedup_over_torch'],
                                 TARGETS['backend_speedup_min'], higher_is_better=True))
            rows.append(_verdict(f'{name}: fraction of the float32 matmul rate',
                                 best['fraction_of_reference'],
                                 TARGETS['backend_flop_rate_fraction_min'],
                                 higher_is_better=True))
    if contention and 'skipped' not in contention:
        for run in contention['runs']:
            for situation, s in run['situations'].items():
                if situation == 'alone':
                    continue
                rows.append(_verdict(f'replay beside {situation}, worst trial ({run["variant"]})'
                                     ', slowdown', s['worst_slowdown'],
                                     TARGETS['contention_slowdown_max'], higher_is_better=False))
            difference = max(s['max_trajectory_difference_m']
                             for s in run['situations'].values())
            rows.append(_verdict(f'same trajectory under contention ({run["variant"]}), m',
                                 difference, TARGETS['contention_trajectory_difference_m_max'],
                                 higher_is_better=False))
    return rows


def refine_fraction(refine) -> float:
    """Return the refinement's cost over the tracker's time with it off, per frame.

    The refinement's own stage time when the tracker reports it (measured on the frames it
    ran on, so drifting machine load between the two runs does not enter), else the
    difference of the two runs' medians.
    """
    if refine.get('refine_stage_fraction_of_tracker') is not None:
        return refine['refine_stage_fraction_of_tracker']
    return refine['extra_fraction_of_tracker']


def _verdict(what, value, target, higher_is_better):
    met = value >= target if higher_is_better else value <= target
    if met:
        by = 'met'
    elif higher_is_better:
        short = 100 * (target - value) / target
        by = f'missed: {value / target:.2f}x the target ({short:.0f} % short)'
    else:
        over = 100 * (value - target) / target
        by = f'missed: {value / target:.2f}x the target ({over:.0f} % over)'
    return {'what': what, 'value': value, 'target': target, 'met': bool(met), 'by': by}


def _ms(stats) -> str:
    if not stats:
        return 'n/a'
    return f'{stats["median_ms"]:.2f} / {stats["p90_ms"]:.2f}'


def _speed_tables(speed) -> List[str]:
    lines = [f'Device: **{speed["device"]}**, torch {speed["torch"]}, '
             f'`torch.set_num_threads({speed["threads"]})`.', '']
    lines += ['| reference | median ms | GFLOP/s (median) | GFLOP/s (best) |', '|---|---|---|---|']
    for key, ref in list(speed['references'].items()) + [('after', speed['reference_after'])]:
        name = ref['what'] + (' (again, after the model runs)' if key == 'after' else '')
        lines.append(f'| {name} | {ref["median_ms"]:.2f} | {ref["gflops_per_s"]:.1f} | '
                     f'{ref["gflops_per_s_best"]:.1f} |')
    for run in speed['runs']:
        lines += ['', f'### {run["label"]}', '', f'Weights: {run["weights"]}. Times in ms, '
                  'median / p90.', '', '| stage | median / p90 ms |', '|---|---|']
        lines += _stage_rows(run) + _ratio_rows(run['derived'])
        lines += _throughput_rows(run)
        if 'variants_depth_plus_4_pass' in run:
            lines += ['', 'Before/after, depth + 4-pass egomotion, same run:', '',
                      '| variant | median / p90 ms | speed-up vs before |', '|---|---|---|']
            for row in run['variants_depth_plus_4_pass']:
                lines.append(f'| {row["variant"]} | {_ms(row)} | '
                             f'{row["speedup_vs_before"]:.2f}x |')
        lines += ['', f'One PFT epoch = {run["stages"]["pft_epoch"]["contains"]}']
    return lines


def _stage_rows(run) -> List[str]:
    """Return the per-stage rows of one run of the speed section (ms, median / p90)."""
    st = run['stages']
    lines = [f'| pre-processing (uint8 {KITTI_SIZE[1]}x{KITTI_SIZE[0]} RGB -> resize '
             f'-> tensor) | {_ms(st["preprocess"])} |',
             f'| depth forward (1 frame) | {_ms(st["depth_forward"])} |',
             '| one egomotion pass (one network call, forward + inverse batched) | '
             f'{_ms(st["egomotion_network_call_fwd_inv"])} |',
             f'| warp (forward + inverse batched) | {_ms(st["warp_fwd_inv"])} |',
             '| warp, pixel grid rebuilt every call | '
             f'{_ms(st["warp_fwd_inv_grid_rebuilt"])} |']
    for p in PASSES:
        lines.append(f'| {p}-pass egomotion (fwd + inv, with final warp) | '
                     f'{_ms(st["egomotion_passes_fwd_inv"][str(p)])} |')
    for p in PASSES:
        lines.append(f'| depth + {p}-pass egomotion (the per-frame network work) | '
                     f'{_ms(st["depth_plus_egomotion_fwd_inv"][str(p)])} |')
    for p in (1, 4):
        lines.append(f'| depth + {p}-pass egomotion, forward direction only | '
                     f'{_ms(st["depth_plus_egomotion_forward_only"][str(p)])} |')
    pft = st['pft_epoch']
    lines.append(f'| one PFT epoch (see below) | {_ms(pft)} |')
    lines.append(f'| PFT fixed cost per window (weight copy, initial + averaged '
                 f'predictions) | {pft["fixed_cost_ms"]:.2f} |')
    tr = run['tracker_per_frame_4_pass']
    lines.append(f'| **whole tracker per frame** (Tracker.track, 4 passes, camera-height '
                 f'scale) | {_ms(tr["total"])} |')
    for name, stats in tr['stages'].items():
        lines.append(f'| &nbsp; of which {name} | {_ms(stats)} |')
    return lines + _refine_rows(run.get('refine_per_frame_4_pass'))


def _refine_rows(refine) -> List[str]:
    """Return the rows of the pose refinement's cost (refine off vs on, same frames)."""
    if not refine:
        return []
    if 'skipped' in refine:
        return [f'| pose refinement (egomotion.refine) | not measured: {refine["skipped"]} |']
    lines = [f'| **whole tracker per frame, egomotion.refine: photometric** | '
             f'{_ms(refine["refine_on"])} |']
    if refine.get('refine_stage'):
        lines.append(f'| &nbsp; of which the refinement stage | {_ms(refine["refine_stage"])} '
                     f'({100 * refine["refine_stage_fraction_of_tracker"]:.1f} % of the '
                     'tracker with refine off) |')
    lines.append(f'| refinement cost per frame (median on - median off) | '
                 f'{refine["extra_ms"]:.2f} ({100 * refine["extra_fraction_of_tracker"]:.1f} % '
                 'of the tracker with refine off) |')
    return lines


def _ratio_rows(d) -> List[str]:
    """Return the run's ratios next to the paper's (Titan V)."""
    return ['', '| ratio | this run | paper (Titan V) |', '|---|---|---|',
            f'| 4-pass / 1-pass, depth + egomotion (fwd + inv) | '
            f'{d["four_over_one_depth_plus_egomotion"]:.3f} | 27/18 = '
            f'{d["paper_four_over_one"]:.3f} |',
            f'| 4-pass / 1-pass, depth + egomotion (forward only) | '
            f'{d["four_over_one_depth_plus_egomotion_forward_only"]:.3f} | 27/18 = '
            f'{d["paper_four_over_one"]:.3f} |',
            f'| 4-pass / 1-pass, egomotion alone | '
            f'{d["four_over_one_egomotion_only"]:.3f} | – |',
            f'| PFT epoch / 4-pass forward | {d["pft_epoch_over_four_pass_forward"]:.3f}'
            f' | 32/27 = {d["paper_pft_epoch_over_four_pass"]:.3f} |']


def _throughput_rows(run) -> List[str]:
    """Return the FLOP throughput rows of the run against the matmul reference of the same run."""
    d = run['derived']
    lines = ['', f'Throughput against the {d["reference"]} of this run:', '',
             '| passes | GFLOP / frame | GFLOP/s achieved | fraction of the matmul rate |',
             '|---|---|---|---|']
    for p in PASSES:
        t = d['throughput'][str(p)]
        lines.append(f'| {p} | {t["gflop_per_frame"]:.3f} | {t["gflops_per_s"]:.1f} | '
                     f'{100 * t["fraction_of_reference"]:.1f} % |')
    lines.append(f'| depth forward alone | {run["flops_depth_forward"] / 1e9:.3f} | '
                 f'{d["depth_forward_gflops_per_s"]:.1f} | '
                 f'{100 * d["depth_forward_fraction_of_reference"]:.1f} % |')
    return lines


def render(results: Dict[str, object], gpu: Sequence[Dict[str, object]] = ()) -> str:
    """Return the markdown report of a results dict (and of committed GPU results)."""
    before, after = results['conditions_before'], results['conditions_after']
    lines = ['# tcsfm_ros benchmarks', '',
             f'Command: `{results["command"]}` ({results["wall_s"]:.0f} s). '
             f'Threads: `torch.set_num_threads({results["threads"]})`. '
             f'`tcsfm train` processes running: {before["tcsfm_train_processes"]} at the start, '
             f'{after["tcsfm_train_processes"]} at the end; load average at the start '
             f'{_load(before)}, at the end {_load(after)}.', '']
    if results['quick']:
        lines += ['**Quick run** (tiny sizes, few repetitions): a test of the machinery, not '
                  'figures to quote.', '']
    lines += ['## Targets', '', '| target | measured | goal | verdict |', '|---|---|---|---|']
    for row in results['verdicts']:
        value = 'n/a' if row['value'] is None else f'{row["value"]:.3f}'
        goal = row['target'] if isinstance(row['target'], str) else f'{row["target"]:g}'
        lines.append(f'| {row["what"]} | {value} | {goal} | {row["by"]} |')
    if 'speed' in results:
        lines += ['', '## Latency and throughput (CPU)', ''] + _speed_tables(results['speed'])
    lines += ['', '## GPU', '']
    if gpu:
        for entry in gpu:
            lines += [f'From `benchmarks/{entry["file"]}` (`benchmarks/gpu.sh`).', '']
            lines += _speed_tables(entry['speed'])
    else:
        lines.append('GPU figures are **not measured yet**: no GPU was available to this run. '
                     '`benchmarks/gpu.sh` (ROS-free core only, under 6 minutes) writes '
                     '`benchmarks/gpu_<card>.json` on a machine with one; this report includes '
                     'it when it is committed.')
    sections = (('backends', 'Inference backends (CPU)', backend_tables),
                ('contention', 'Contention (replay beside other processes)', contention_tables),
                ('geometry', 'The geometric stage (corners, essential matrix, road step)',
                 geometry_tables),
                ('node', 'Node overhead (vo_node over real ROS 2)', _node_tables),
                ('accuracy', 'Accuracy', _accuracy_tables))
    for key, title, tables in sections:
        if key in results:
            lines += ['', f'## {title}', ''] + _section_lines(results[key], tables)
    return '\n'.join(lines) + '\n'


def _load(conditions) -> str:
    load = conditions.get('load_average_1_5_15')
    return 'n/a' if not load else '/'.join(f'{x:.2f}' for x in load)


def _node_tables(node) -> List[str]:
    lines = []
    for label, result in node.items():
        lines += [f'### {label}', '', result['conditions'] + '.', '',
                  f'Bare tracker (no ROS, same process, same frames): '
                  f'{_ms(result["bare_tracker"])} ms.', '',
                  '| mode | end-to-end ms | camera publish ms | tracker in node ms | overhead ms '
                  '| overhead / tracker | sustained out Hz (in Hz) | published / odometry out |',
                  '|---|---|---|---|---|---|---|---|']
        for mode, f in result['modes'].items():
            s = f['sustained']
            fraction = f.get('overhead_fraction_of_tracker')
            fraction = 'n/a' if fraction is None else f'{100 * fraction:.1f} %'
            camera = _ms(f['camera_publish']) if f.get('camera_publish') else 'n/a'
            lines.append(f'| {mode} | {_ms(f["end_to_end"])} | {camera} | '
                         f'{_ms(f["tracker_in_node"])} | '
                         f'{_ms(f["overhead"])} | {fraction} | {s["output_rate_hz"]:.2f} '
                         f'({s["published_rate_hz"]:.1f}) | {s["published"]} / '
                         f'{s["odometry_out"]} |')
        lines.append('')
    return lines
