"""Files for use outside rh5opt: the 1 kHz trajectory for the robot, atomic writing."""

from rh5opt.export.atomic import atomic_output, write_text_atomic
from rh5opt.export.trajectory import Resampled, export_trajectory, resample, write_trajectory

__all__ = [
    "Resampled",
    "atomic_output",
    "export_trajectory",
    "resample",
    "write_text_atomic",
    "write_trajectory",
]
