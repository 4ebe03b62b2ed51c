"""Resource use of a run: CPU time and peak RSS of this process and its worker children.

A background thread samples the RSS so the peak is measured, not guessed; CPU comes from
process times (children included) at the end, so the figures are the whole run's.
"""

from __future__ import annotations

import threading
import time
from typing import Any

__all__ = ["ResourceMonitor"]


class ResourceMonitor:
    """Samples the RSS of this process and its children (local mapping's bundle-adjustment
    worker) in a background thread; CPU from process times, children included, at the end:
    the sweep's CPU % and Mem % are the whole run's."""

    def __init__(self, interval: float = 0.05) -> None:
        import psutil

        self._proc = psutil.Process()
        self._interval = interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rss-sampler", daemon=True)
        self.peak_rss = self._proc.memory_info().rss
        self._t0 = 0.0
        self._cpu0 = 0.0
        self.wall = 0.0
        self.cpu = 0.0

    def _children(self) -> list[Any]:
        import psutil

        try:
            return list(self._proc.children(recursive=True))
        except psutil.Error:
            return []

    def _cpu_time(self) -> float:
        """User + system seconds of this process, its reaped children and its live ones."""
        import psutil

        t = self._proc.cpu_times()
        total = t.user + t.system + t.children_user + t.children_system
        for child in self._children():
            try:
                ct = child.cpu_times()
            except psutil.Error:
                continue
            total += ct.user + ct.system
        return float(total)

    def _rss(self, children: list[Any] | None = None) -> int:
        """RSS of this process plus its live children (bytes); ``children`` reuses a list
        (finding children scans every process on the machine, ~1.6 ms at 70 processes)."""
        import psutil

        rss = int(self._proc.memory_info().rss)
        for child in self._children() if children is None else children:
            try:
                rss += int(child.memory_info().rss)
            except psutil.Error:
                continue
        return rss

    def _run(self) -> None:
        # children are re-listed about once a second, their RSS read on every sample
        relist = max(1, round(1.0 / self._interval))
        children: list[Any] = []
        k = 0
        while not self._stop.wait(self._interval):
            if k % relist == 0:
                children = self._children()
            k += 1
            self.peak_rss = max(self.peak_rss, self._rss(children))

    def __enter__(self) -> ResourceMonitor:
        self._t0 = time.perf_counter()
        self._cpu0 = self._cpu_time()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.peak_rss = max(self.peak_rss, self._rss())
        self.wall = time.perf_counter() - self._t0
        self.cpu = self._cpu_time() - self._cpu0

    @property
    def rss_now(self) -> int:
        """Current RSS of this process and its children (bytes)."""
        return self._rss()

    def figures(self) -> dict[str, float]:
        """cpu_percent (of all logical cores), mem_percent (peak RSS of total RAM), MiB."""
        import psutil

        cores = psutil.cpu_count(logical=True) or 1
        total = psutil.virtual_memory().total
        return {
            "cpu_percent": round(100.0 * self.cpu / max(self.wall * cores, 1e-9), 2),
            "mem_percent": round(100.0 * self.peak_rss / total, 3),
            "peak_rss_mib": round(self.peak_rss / 2**20, 1),
        }
