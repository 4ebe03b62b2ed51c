"""Joining a Ray cluster (or starting a local Ray) for the workbench's parallel jobs.

The sweep runner (``tuning``) and the closed-loop Monte Carlo (``control_loop``) both farm runs
out to Ray and may not import each other, so the start-up they share lives here. Ray is an
optional extra: it is imported only when :func:`start_ray` is entered.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from vslam.errors import VslamError

__all__ = ["start_ray"]


@contextmanager
def start_ray(address: str | None, *, error: type[VslamError], missing: str,
              num_cpus: int | None = None, prefix: str = "") -> Iterator[Any]:
    """Yield the ``ray`` module joined to the cluster at ``address`` (or a local Ray of
    ``num_cpus``; None: all CPUs) and shut Ray down on exit if this call started it.

    A process already connected keeps its connection (and it is not shut down). Ray not
    installed raises ``error(missing)``; a failed connection raises
    ``error(f"{prefix}cannot connect to Ray at …: …")``, so each caller keeps its own words.
    """
    try:
        import ray
    except ImportError as err:
        raise error(missing) from err
    started = False
    if not ray.is_initialized():
        try:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=num_cpus, log_to_driver=False, include_dashboard=False)
        except (ConnectionError, RuntimeError, ValueError) as err:
            where = address or "a local Ray"
            raise error(f"{prefix}cannot connect to Ray at {where}: {err}") from err
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()
