"""Test-wide rules. A test that starts a process or opens a socket must say so with
``@pytest.mark.sitl``: ``python -m pytest -m "not sitl"`` is the fast run without either, and this
guard makes an unmarked test that tries one fail instead of slowing that run down."""

from __future__ import annotations

import multiprocessing.process
import socket
import subprocess
from collections.abc import Iterator
from typing import Any

import pytest

from etmav.core.ports import PortReservation, reserve_offset


@pytest.fixture(autouse=True)
def _no_io_unless_marked(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    if request.node.get_closest_marker("sitl") is not None:
        return
    name = request.node.nodeid

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError(f"{name} starts a process or opens a socket: mark it sitl")

    monkeypatch.setattr(socket, "socket", refuse)
    monkeypatch.setattr(subprocess, "Popen", refuse)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", refuse)


@pytest.fixture
def port_offset() -> Iterator[int]:
    """A PX4-style port offset held by this test alone (see :mod:`etmav.core.ports`)."""
    with reserve_offset(8) as r:
        yield r.offset


__all__ = ["PortReservation"]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A test that starts processes or sockets is run up to three times (pytest-rerunfailures;
    the summary counts each rerun as R). Its flights are paced by the wall clock and need about a
    core each (simulator, daemons): on a 2-core machine two of them at once (the two workers)
    can starve each other into a latency failsafe or a setpoint rate 15 % short, measured. A
    test that fails three times fails; one that fails on every machine still fails every time."""
    # the longest first: a test of a minute or more that started last would run alone at the
    # end, with the other worker idle (the two workers take tests in this order)
    items.sort(key=lambda item: item.get_closest_marker("long") is None)
    for item in items:
        if item.get_closest_marker("sitl") is not None:
            item.add_marker(pytest.mark.flaky(reruns=2))
        if _uses_a_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


def _uses_a_module_fixture(item: pytest.Item) -> bool:
    """Whether a test shares a fixture with its module (a flight flown once for all its tests):
    with ``--dist loadgroup`` the tests that share one run on one worker, so that the flight is
    flown once, while every other test goes to whichever worker is free (the load balances)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(d.scope == "module" for defs in info.name2fixturedefs.values() for d in defs)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    """A flying test that failed forgets its module's shared flight, so that its rerun flies
    again: a rerun that read the same starved flight once more would fail the same way (the
    fixture is cached per module, and pytest-rerunfailures re-runs only fixtures that raised).
    The tests that passed on the old flight keep their verdicts; the later ones read the new."""
    report = yield
    if report.when == "call" and report.failed and item.get_closest_marker("sitl") is not None:
        info = getattr(item, "_fixtureinfo", None)
        request = getattr(item, "_request", None)
        for defs in [] if info is None or request is None else info.name2fixturedefs.values():
            for d in defs:
                if d.scope == "module" and d.cached_result is not None:
                    d.finish(request)  # its finalizers run, its value forgotten
    return report
