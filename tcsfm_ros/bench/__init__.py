"""``tcsfm bench``'s protocol: latency, throughput, node overhead and accuracy, measured.

Every figure is measured in the run that writes it, and every target is a ratio of two figures
from that run, so the load of the machine cancels as far as it can. Sections:

* ``speed`` (:mod:`~tcsfm_ros.bench.speed`; ROS-free, what ``benchmarks/gpu.sh``
  runs on a GPU): reference matmul rates, per-stage latency of the authors' architecture at
  192x640 and of the shipped one at its own size for 1, 2, 4 and 8 passes, FLOPs per frame,
  one PFT epoch, the whole tracker per frame with the photometric pose refinement off and on,
  and the before/after of the speed-up options.
* ``backends`` (:mod:`~tcsfm_ros.bench.backends`): depth + 4-pass egomotion on
  every installed ``inference.backend`` at 192x640 and at the shipped size, interleaved: ms,
  GFLOP/s, fraction of the matmul rate of the same run, speed-up over torch, difference.
* ``contention`` (:mod:`~tcsfm_ros.bench.contention`): ``tcsfm replay`` of the
  KITTI 06 bag alone, beside a busy loop and beside a 2-thread PyTorch matmul loop, several
  trials each, per waiting policy and backend: per-frame times, slowdown, same trajectory.
* ``node`` (:mod:`~tcsfm_ros.bench.node`, the ROS part in
  :mod:`tcsfm_ros.ros.bench_node`): image-in -> Odometry-out latency of ``vo_node`` over real
  ROS 2 in a loopback-only network namespace, minus the tracker's own time, and the sustained
  rate in ``latest`` and ``all`` modes.
* ``accuracy`` (:mod:`~tcsfm_ros.bench.accuracy`): the model (1-pass, 4-pass,
  4-pass + PFT) and the baselines on the real KITTI excerpts of the ``--data`` folder and the
  held-out synthetic routes.

Timing: ``torch.set_num_threads(threads)``, wall clock with ``time.perf_counter`` on the CPU;
on CUDA each sample is bracketed by CUDA events after a ``synchronize``
(:mod:`~tcsfm_ros.bench.timing`). The first samples of every measurement are
warm-up and discarded. Times in ms.
"""

from tcsfm_ros.bench.accuracy import BenchError
from tcsfm_ros.bench.report import render, TARGETS, verdicts
from tcsfm_ros.bench.run import BenchSettings, run_bench, SECTIONS, write_results
from tcsfm_ros.bench.speed import PAPER_MS, PASSES

__all__ = ['BenchError', 'BenchSettings', 'PAPER_MS', 'PASSES', 'render', 'run_bench',
           'SECTIONS', 'TARGETS', 'verdicts', 'write_results']
