"""CPU burnt by PyTorch's OpenMP pool while it waits, per waiting policy (issue 21).

A 2-thread 256^2 matmul, then 5 ms of sleep, 100 times: the work of a frame, then the wait
for the next one. Each policy runs in a fresh process (OpenMP reads the policy when PyTorch
loads). Prints the process's CPU seconds and wall seconds per policy::

    .venv/bin/python benchmarks/spin_wait.py
"""

import os
import subprocess
import sys

CHILD = """
import resource, time, torch
torch.set_num_threads(2)
a = torch.randn(256, 256)
start, used = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
for _ in range(100):
    (a @ a).sum()
    time.sleep(0.005)
end = resource.getrusage(resource.RUSAGE_SELF)
cpu = end.ru_utime - used.ru_utime + end.ru_stime - used.ru_stime
print(f'{cpu:.3f} {time.perf_counter() - start:.3f}')
"""
POLICIES = {'OpenMP default (unset)': {},
            'OMP_WAIT_POLICY=PASSIVE': {'OMP_WAIT_POLICY': 'PASSIVE'},
            'PASSIVE + GOMP_SPINCOUNT=300000 (the bench\'s "before")':
                {'OMP_WAIT_POLICY': 'PASSIVE', 'GOMP_SPINCOUNT': '300000'},
            'OMP_WAIT_POLICY=ACTIVE': {'OMP_WAIT_POLICY': 'ACTIVE'}}


def main() -> int:
    """Run the child once per policy and print CPU and wall seconds."""
    print(f'load average before: {os.getloadavg()}')
    for name, values in POLICIES.items():
        env = {k: v for k, v in os.environ.items()
               if k not in ('OMP_WAIT_POLICY', 'GOMP_SPINCOUNT', 'OMP_NUM_THREADS')}
        env.update(values)
        out = subprocess.run([sys.executable, '-c', CHILD], env=env, capture_output=True,
                             text=True, check=True).stdout.split()
        print(f'{name}: {out[0]} s CPU over {out[1]} s wall')
    return 0


if __name__ == '__main__':
    sys.exit(main())
