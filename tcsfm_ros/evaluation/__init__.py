"""Benchmark metrics (KITTI, ATE/RPE, depth, ScanNet) and experiments (not implemented yet)."""
