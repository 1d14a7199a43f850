"""Start processes side by side, collect how each ended (a plain helper of the ROS tests)."""

import subprocess
from typing import Dict, Hashable, List, Tuple


def run_side_by_side(commands: Dict[Hashable, List[str]],
                     timeout_s: float = 60.0) -> Dict[Hashable, Tuple[int, str, str]]:
    """Start every ``argv`` of ``commands`` at once; return ``{key: (status, stdout, stderr)}``.

    For independent processes expected to stop by themselves (e.g. a node refusing to start):
    together they take about the time of the slowest instead of the sum. One still running
    after ``timeout_s`` is killed and its (failing) status returned; none is left behind.
    """
    processes, ends = {}, {}
    try:
        for key, argv in commands.items():
            processes[key] = subprocess.Popen(argv, stdout=subprocess.PIPE,
                                              stderr=subprocess.PIPE, text=True)
        for key, process in processes.items():
            try:
                stdout, stderr = process.communicate(timeout=timeout_s)
            except subprocess.TimeoutExpired:  # it did not stop by itself: its test fails
                process.kill()
                stdout, stderr = process.communicate()
            ends[key] = (process.returncode, stdout, stderr)
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.kill()
                process.communicate()
    return ends
