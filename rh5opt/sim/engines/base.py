"""What every engine adapter provides: state in Pinocchio's convention, a controlled step,
and the contacts with the ground.

Conventions (those of the rest of rh5opt): ``q = [base position, base quaternion (x, y, z,
w), joints in the order of the whole robot's Pinocchio model]``, ``v = [base linear
velocity, base angular velocity (both in the base frame), joint velocities]``. Contact
points are world positions on the ground with the force the ground exerts on the robot
(world axes), labelled with the URDF link that touches.
"""

from __future__ import annotations

import abc
import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from rh5opt.sim.controller import Gains
from rh5opt.sim.model import SimModel


@dataclass(frozen=True)
class ContactSet:
    """The robot's contacts with the ground: per point the URDF link that touches, the
    point (world, on the ground) and the force of the ground on the robot (world axes)."""

    links: tuple[str, ...]
    positions: np.ndarray  # (n, 3)
    forces: np.ndarray  # (n, 3)

    @classmethod
    def empty(cls) -> ContactSet:
        return cls((), np.zeros((0, 3)), np.zeros((0, 3)))


@contextlib.contextmanager
def quiet_native_output() -> Iterator[None]:
    """Silence what an engine's C code prints on file descriptors 1 and 2 (PyBullet's build
    banner and URDF warnings); Python's own streams are untouched."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
    finally:
        for fd in saved:
            os.close(fd)


def cross3(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (numpy.cross costs ~40 µs a call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def quaternion_matrix(xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = xyzw
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class Engine(abc.ABC):
    """A physics engine running the whole robot under the joint PD of
    :mod:`rh5opt.sim.controller` (see there for the discretization each adapter uses)."""

    #: Engine name as given to ``rh5opt simulate --engine``.
    name: str = ""

    def __init__(self, model: SimModel, gains: Gains, dt: float) -> None:
        self.model = model
        self.gains = gains
        self.dt = float(dt)
        self.effort = model.effort_limit

    @property
    @abc.abstractmethod
    def version(self) -> str:
        """The engine package's version."""

    @abc.abstractmethod
    def settings(self) -> dict[str, Any]:
        """The engine's integration and contact settings, for ``sim.json``."""

    @abc.abstractmethod
    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """Put the robot in state (q, v)."""

    @abc.abstractmethod
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The current (q, v)."""

    @abc.abstractmethod
    def step(self, q_ref: np.ndarray, v_ref: np.ndarray, feedforward: np.ndarray,
             push: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one step of ``dt`` under the PD toward the joint reference (q_ref, v_ref)
        with ``feedforward`` torques and the ``push`` force (N, world) at the base origin.
        Returns the joint torques applied (explicit part) and which joints saturated."""

    @abc.abstractmethod
    def contacts(self) -> ContactSet:
        """The robot's contacts with the ground after the last step."""

    def close(self) -> None:
        """Release the engine's resources."""
