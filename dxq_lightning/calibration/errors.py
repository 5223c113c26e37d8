"""The error of a calibration run's bad input: an option, a file or the data (exit code 2 of ``dxq calibrate``)."""

from __future__ import annotations


class CalibrateError(Exception):
    """A user error: bad option, file or data. The message names what to fix."""
