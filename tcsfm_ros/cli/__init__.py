"""The ``tcsfm`` command line: one command with subcommands."""

from tcsfm_ros.core.threads import prefer_passive_waiting as _prefer_passive_waiting

# Before torch loads OpenMP, which reads its waiting policy once: the pools sleep instead of
# spinning against other processes (an OMP_WAIT_POLICY set by the user wins).
_prefer_passive_waiting()
