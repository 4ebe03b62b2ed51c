"""vslam.cluster.start_ray: who starts Ray shuts it down, errors keep each caller's words.

Ray itself is replaced by a recording stand-in here (the real start-up is exercised by the
sweep's Ray tests in ``tests/tuning/test_runner.py`` and ``tests/tuning/test_ray_cluster.py``).
"""

from __future__ import annotations

import sys
from types import SimpleNamespace
from typing import Any

import pytest

from vslam.cluster import start_ray
from vslam.errors import ControlError, SweepError, VslamError


class _FakeRay(SimpleNamespace):
    """Records init/shutdown calls; ``init`` raises ``fail`` when set."""

    def __init__(self, initialized: bool = False, fail: Exception | None = None) -> None:
        super().__init__(calls=[], up=initialized, fail=fail)

    def is_initialized(self) -> bool:
        return bool(self.up)

    def init(self, **kwargs: Any) -> None:
        self.calls.append(("init", kwargs))
        if self.fail is not None:
            raise self.fail
        self.up = True

    def shutdown(self) -> None:
        self.calls.append(("shutdown", {}))
        self.up = False


def test_started_here_is_shut_down_even_on_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """A local Ray started by the call gets the CPU count and is shut down when the block
    ends, also when it ends by an exception."""
    ray = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", ray)
    with pytest.raises(KeyError), start_ray(None, num_cpus=3, error=SweepError,
                                            missing="no ray") as got:
        assert got is ray and ray.up
        raise KeyError("boom")
    assert ray.calls == [("init", {"num_cpus": 3, "log_to_driver": False,
                                   "include_dashboard": False}), ("shutdown", {})]


def test_a_cluster_address_is_joined_and_an_existing_session_kept(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """An address is joined as given; a process already connected is left connected."""
    ray = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", ray)
    with start_ray("10.0.0.1:6379", error=SweepError, missing="no ray"):
        pass
    assert ray.calls == [("init", {"address": "10.0.0.1:6379", "log_to_driver": False}),
                         ("shutdown", {})]
    ray = _FakeRay(initialized=True)
    monkeypatch.setitem(sys.modules, "ray", ray)
    with start_ray("10.0.0.1:6379", error=SweepError, missing="no ray"):
        pass
    assert ray.calls == [] and ray.up


@pytest.mark.parametrize("err", [ConnectionError("refused"), RuntimeError("version mismatch"),
                                 ValueError("bad address")])
def test_a_failed_connection_is_the_callers_error(monkeypatch: pytest.MonkeyPatch,
                                                  err: Exception) -> None:
    """Ray's connection errors become the caller's VslamError with its prefix; nothing to
    shut down."""
    ray = _FakeRay(fail=err)
    monkeypatch.setitem(sys.modules, "ray", ray)
    with pytest.raises(ControlError) as caught, start_ray("h:1", error=ControlError,
                                                          missing="x", prefix="--ray-address: "):
        pytest.fail("the block must not run")
    assert str(caught.value) == f"--ray-address: cannot connect to Ray at h:1: {err}"
    assert isinstance(caught.value, VslamError)
    assert [c[0] for c in ray.calls] == ["init"]
    with (pytest.raises(SweepError, match=r"^cannot connect to Ray at a local Ray: "),
          start_ray(None, error=SweepError, missing="x")):
        pass


def test_ray_missing_is_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the [cluster] extra: the caller's error with the caller's message."""
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with (pytest.raises(SweepError, match=r"^--executor ray needs Ray$"),
          start_ray(None, error=SweepError, missing="--executor ray needs Ray")):
        pass
