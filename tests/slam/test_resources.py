"""vslam.slam.resources.ResourceMonitor against work of known size: CPU seconds burnt in the
process and in a reaped child are counted, and a transient allocation freed before the end
still shows in the peak RSS (sampled, not read once at the end)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import psutil

from vslam.slam.resources import ResourceMonitor


def _burn(cpu_s: float) -> None:
    """Spin until this process has used ``cpu_s`` more CPU seconds (load-independent)."""
    end = time.process_time() + cpu_s
    x = 0
    while time.process_time() < end:
        x += 1


def test_cpu_of_the_process_and_its_reaped_children_is_counted() -> None:
    child = "import time\nend = time.process_time() + 0.3\nwhile time.process_time() < end: pass"
    with ResourceMonitor() as mon:
        _burn(0.3)
        subprocess.run([sys.executable, "-c", child], check=True)
    assert 0.6 <= mon.cpu < 3.0  # 0.3 s here + 0.3 s in the child (+ interpreter start-up)
    assert mon.wall >= mon.cpu / (psutil.cpu_count(logical=True) or 1)
    fig = mon.figures()
    cores = psutil.cpu_count(logical=True) or 1
    assert fig["cpu_percent"] == round(100.0 * mon.cpu / (mon.wall * cores), 2)


_FREED_PEAK = """
import json, time
import numpy as np
from vslam.slam.resources import ResourceMonitor
size = 96 * 2**20
with ResourceMonitor(interval=0.02) as mon:
    base = mon.rss_now
    block = np.ones(size, dtype=np.uint8)  # pages touched: resident
    deadline = time.monotonic() + 10.0
    while mon.peak_rss < base + 0.8 * size and time.monotonic() < deadline:
        time.sleep(0.05)  # give the sampler thread its turn (the machine may be loaded)
    del block
print(json.dumps([base, mon.peak_rss, mon.rss_now, size, mon.figures()["peak_rss_mib"]]))
"""


def test_a_freed_allocation_still_shows_in_the_peak() -> None:
    """A 96 MiB block freed before the end shows in the peak, not in the RSS at the end. Run in
    a fresh interpreter: a test worker's children (Ray's processes) come and go and its heap
    may already hold freed pages, either of which can hide 96 MiB in the worker itself."""
    proc = subprocess.run([sys.executable, "-c", _FREED_PEAK], capture_output=True, text=True,
                          check=True, timeout=120)
    base, peak, after, size, peak_mib = json.loads(proc.stdout)
    assert peak >= base + 0.8 * size
    assert after < base + 0.5 * size  # freed: the end-of-run RSS alone would have missed it
    assert peak_mib == round(peak / 2**20, 1)
