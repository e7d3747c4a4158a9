"""Driver plugins: found through the ``relayswarm.drivers`` entry-point group.

A third-party package adds a robot by declaring, in its own pyproject::

    [project.entry-points."relayswarm.drivers"]
    mybot = "mybot.driver:MyBotDriver"

where the object has ``from_config_file(path) -> Driver``. ``sim`` and ``ros2`` ship here;
they are also known without installed metadata (a source checkout run in place), so the
built-ins never vanish because ``pip install -e .`` was not rerun.

:class:`Lifecycle` adds the hardware lifecycle around the runner's open/close without
changing the runner: open -> activate (the motors may move from here on) ... deactivate
(stop, and refuse to move) -> close, for drivers that have activate/deactivate.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from common.messages import Command, Observation, Telemetry

GROUP = "relayswarm.drivers"
BUILTIN = {"sim": "agent.drivers.sim:SimDriver", "ros2": "agent.drivers.ros2:Ros2Driver"}


class UnknownDriver(LookupError):
    """No installed driver has that name."""


@dataclass(frozen=True)
class DriverInfo:
    name: str
    target: str  # "module:attr"
    distribution: str  # the package that provides it ("relayswarm", or built-in)


def available() -> dict[str, DriverInfo]:
    """Every driver by name: the installed entry points, then the built-ins not among them."""
    found: dict[str, DriverInfo] = {}
    for ep in entry_points(group=GROUP):
        dist = ep.dist.name if ep.dist is not None else "?"
        found.setdefault(ep.name, DriverInfo(ep.name, ep.value, dist))
    for name, target in BUILTIN.items():
        found.setdefault(name, DriverInfo(name, target, "relayswarm (built-in)"))
    return dict(sorted(found.items()))


def load(name: str) -> Any:
    """The driver class (or factory) registered under name."""
    info = available().get(name)
    if info is None:
        raise UnknownDriver(
            f"no driver named {name!r}; installed: {', '.join(available()) or 'none'}"
        )
    module, _, attr = info.target.partition(":")
    obj: Any = import_module(module)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


def from_config(name: str, config: Path) -> Any:
    """A driver built from its config file (every driver but ``sim`` takes one)."""
    factory = load(name)
    make = getattr(factory, "from_config_file", None)
    if make is None:
        raise UnknownDriver(f"driver {name!r} cannot be built from a config file")
    return make(config)


class Lifecycle:
    """Wraps a driver so the runner's open/close also activate/deactivate it."""

    def __init__(self, driver: Any) -> None:
        self.driver = driver

    def open(self) -> Any:
        assignment = self.driver.open()
        activate = getattr(self.driver, "activate", None)
        if activate is not None:
            try:
                activate()
            except BaseException:
                self.driver.close()
                raise
        return assignment

    def read(self, timeout: float) -> Observation | None:
        return self.driver.read(timeout)

    def write(self, command: Command) -> None:
        self.driver.write(command)

    def publish(self, telemetry: Telemetry) -> None:
        self.driver.publish(telemetry)

    @property
    def rejected(self) -> int:
        return int(self.driver.rejected)

    def close(self) -> None:
        deactivate = getattr(self.driver, "deactivate", None)
        try:
            if deactivate is not None:
                deactivate()
        finally:
            self.driver.close()
