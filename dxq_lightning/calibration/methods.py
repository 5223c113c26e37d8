"""The ways to calibrate behind ``--method``, as one :class:`CalibrationMethod` the pipeline drives.

- :class:`ModelMethod` (``dxq``): the trained model and its gated pose layer, ``--iterations`` rounds;
- :class:`DirectMethod` (``mi``): the direct mutual-information + edges fit, one round, no model;
- :class:`ModelThenDirect` (``dxq+mi``): the model's rounds, then one direct round from their result.

:func:`calibration_method` picks one from the options. What differs between them (the input size,
the batch size, the image-swap check, the report's uncertainty views, the direct fit's extra
outputs) is asked of the method, so :func:`~dxq_lightning.calibration.calibrate` runs every one
the same way.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import torch

from dxq_lightning.calibration.direct.calibrate_round import (
    append_to_outputs,
    confidence_lines,
    frame_image_size,
    resolve_method,
)
from dxq_lightning.calibration.errors import CalibrateError
from dxq_lightning.calibration.estimate import (
    FrameEstimate,
    StartFn,
    load_model,
    training_image_size,
    training_pixel_budget,
)
from dxq_lightning.calibration.image_check import ImageCheck
from dxq_lightning.calibration.memory import fit_to_memory
from dxq_lightning.calibration.report_frames import NetworkViews
from dxq_lightning.calibration.rounds import (
    CalibrationRound,
    DirectFitRound,
    ModelRound,
    RoundOutcome,
    run_image_check,
)
from dxq_lightning.data.errors import DataError
from dxq_lightning.data.sizing import network_image_size as aspect_image_size

if TYPE_CHECKING:
    from dxq_lightning.calibration.pipeline import CalibrateOptions
    from dxq_lightning.calibration.summary import CalibrationSummary
    from dxq_lightning.model.calibrator import DXQCalibrator

__all__ = [
    "CalibrationMethod",
    "DirectMethod",
    "ModelMethod",
    "ModelThenDirect",
    "calibration_method",
    "constant_intensity_message",
    "network_image_size",
]

Select = Callable[[int, int | None], list[int]]
"""``select(n, wanted) -> indices``: ``wanted`` of ``range(n)``, spread evenly."""


@runtime_checkable
class CalibrationMethod(Protocol):
    """What :func:`~dxq_lightning.calibration.calibrate` asks of a way to calibrate.

    Attributes:
        name: ``--method`` (``dxq``, ``mi`` or ``dxq+mi``).
        rounds: the rounds it runs, in order (:class:`~dxq_lightning.calibration.rounds.ModelRound`,
            :class:`~dxq_lightning.calibration.rounds.DirectFitRound`).
        calibrator: the model, or None for a method without one.
    """

    name: str
    rounds: list[CalibrationRound]
    calibrator: DXQCalibrator | None

    def image_size(self, args: CalibrateOptions, source: Sequence, indices: Sequence[int]) -> tuple[int, int]:
        """``(H, W)`` the frames are calibrated at."""
        ...

    def fit_batches(self, args: CalibrateOptions, image_size: tuple[int, int], warn: Callable[[str], None]) -> None:
        """Shrink ``args.batch_size`` to what fits in memory, and say through ``warn`` when the network's
        input is far from the size it was trained at."""
        ...

    def image_check(
        self, args: CalibrateOptions, source: Sequence, start: StartFn, image_size: tuple[int, int],
        first: RoundOutcome, select: Select,
    ) -> ImageCheck | None:  # fmt: skip
        """The image-swap check on frames of the first round, or None where it does not apply."""
        ...

    def network_views(self, args: CalibrateOptions, image_size: tuple[int, int]) -> NetworkViews | None:
        """How the report draws the model's uncertainty of a frame, or None without a model."""
        ...

    def finish(self, out: Path, last: RoundOutcome, summary: CalibrationSummary) -> None:
        """Add what only this method has to the written outputs and to ``summary``."""
        ...


UNTRAINED_PIXEL_RATIO = 2.0
"""An input with more than this many times the training pixels, or fewer than its inverse, gets a warning."""


def untrained_size_message(args: CalibrateOptions, checkpoint, image_size: tuple[int, int]) -> str | None:
    """What to tell the user when ``--image_size`` gives the network far more or fewer pixels than it was
    trained with (:data:`UNTRAINED_PIXEL_RATIO`), or None. The model's accuracy there is not measured, and
    an error every frame shares is one that neither the frames' spread nor the start check can see."""
    if args.image_size is None:
        return None  # the size follows the training's
    trained = training_pixel_budget(checkpoint, args.ckpt)
    if trained is None:
        size = training_image_size(checkpoint, args.ckpt)
        if size is None:
            return None
        trained = size[0] * size[1]
    ratio = image_size[0] * image_size[1] / trained
    if 1 / UNTRAINED_PIXEL_RATIO <= ratio <= UNTRAINED_PIXEL_RATIO:
        return None
    return (f"--image_size {image_size[0]} {image_size[1]} gives the network {ratio:.2g}x the {trained} pixels it "
            "was trained with: its accuracy at this size is not measured, and an error all frames share (which "
            "the quality checks cannot see) can grow there; leave --image_size out to use the trained size")  # fmt: skip


def constant_intensity_message(args: CalibrateOptions, estimates: Sequence[FrameEstimate]) -> str | None:
    """What to tell the user when the model reads the LiDAR intensity and some frames' intensities are all
    the same (e.g. ``.npy`` scans of ``x, y, z`` only, read with intensity 0), or None. The network then sees
    a constant channel, an input it was never trained on, so its accuracy there is not measured."""
    frames = sorted({e.index for e in estimates if e.constant_intensity})
    if not frames:
        return None
    return (f"--data {args.data}: {len(frames)} frame(s) have the same LiDAR intensity at every point (a scan "
            "without intensities?), and the model was trained with the intensity as an input "
            "(network.lidar_intensity): its accuracy on such frames is not measured")  # fmt: skip


def network_image_size(args: CalibrateOptions, calibrator, checkpoint, source, indices) -> tuple[int, int]:
    """``--image_size``; else the camera's own aspect at the training pixel budget (a model trained on
    whole images of many cameras); else the training size; else the first frame's size rounded down to 8."""
    if args.image_size is not None:
        H, W = args.image_size
        origin = f"--image_size {H} {W}"
    else:
        budget = training_pixel_budget(checkpoint, args.ckpt)
        size = None if budget is not None else training_image_size(checkpoint, args.ckpt)
        if size is not None:
            (H, W), origin = size, f"the training image size {size[0]}x{size[1]} of {args.ckpt}"
        else:
            frame_size = getattr(source, "image_size", None)
            for i in indices if frame_size is None else ():
                try:
                    frame_size = source[i].image_size
                    break
                except (DataError, ValueError):
                    continue
            if frame_size is None:
                raise CalibrateError(f"--data {args.data}: no frame could be read to find the image size")
            if budget is not None:
                H, W = aspect_image_size(*frame_size, budget)
                origin = (
                    f"the image size {H}x{W} (frames of {frame_size[0]}x{frame_size[1]} at the "
                    f"{budget}-pixel budget of {args.ckpt})"
                )
            else:
                H, W = (s // 8 * 8 for s in frame_size)
                origin = f"the image size {H}x{W} (frames of {frame_size[0]}x{frame_size[1]} rounded down to multiples of 8)"
    smallest = calibrator.smallest_input
    if H % 8 or W % 8 or H < smallest or W < smallest:
        raise CalibrateError(
            f"{origin}: the model needs both sides to be multiples of 8 and at least {smallest}; "
            "pass e.g. --image_size 256 832"
        )
    return int(H), int(W)


class ModelMethod:
    """``dxq``: the trained model on every frame, ``iterations`` rounds, each from the last one's result."""

    name = "dxq"

    def __init__(self, calibrator: DXQCalibrator, checkpoint: dict[str, Any], device: torch.device, iterations: int):
        self.calibrator = calibrator
        self.checkpoint = checkpoint
        self.device = device
        self.rounds: list[CalibrationRound] = [ModelRound(calibrator)] * iterations

    def image_size(self, args: CalibrateOptions, source: Sequence, indices: Sequence[int]) -> tuple[int, int]:
        return network_image_size(args, self.calibrator, self.checkpoint, source, indices)

    def fit_batches(self, args: CalibrateOptions, image_size: tuple[int, int], warn: Callable[[str], None]) -> None:
        if (message := untrained_size_message(args, self.checkpoint, image_size)) is not None:
            warn(message)
        args.batch_size = fit_to_memory(self.calibrator, image_size, args.batch_size, self.device,
                                        args.memory_limit_gb, warn)  # fmt: skip

    def image_check(
        self, args: CalibrateOptions, source: Sequence, start: StartFn, image_size: tuple[int, int],
        first: RoundOutcome, select: Select,
    ) -> ImageCheck | None:  # fmt: skip
        return run_image_check(args, self.calibrator, source, start, image_size, first.estimates, select)

    def network_views(self, args: CalibrateOptions, image_size: tuple[int, int]) -> NetworkViews | None:
        return NetworkViews(self.calibrator, image_size, args.min_points, args.max_points)

    def finish(self, out: Path, last: RoundOutcome, summary: CalibrationSummary) -> None:
        """Nothing to add: the model's rounds are all in ``frames.csv`` and the summary."""


class DirectMethod:
    """``mi``: one direct fit of all frames jointly at their full resolution; no model, no image check."""

    name = "mi"
    calibrator = None

    def __init__(self) -> None:
        self.rounds: list[CalibrationRound] = [DirectFitRound()]

    def image_size(self, args: CalibrateOptions, source: Sequence, indices: Sequence[int]) -> tuple[int, int]:
        return frame_image_size(source, indices)

    def fit_batches(self, args: CalibrateOptions, image_size: tuple[int, int], warn: Callable[[str], None]) -> None:
        """Nothing to fit: the direct fit has no batches."""

    def image_check(
        self, args: CalibrateOptions, source: Sequence, start: StartFn, image_size: tuple[int, int],
        first: RoundOutcome, select: Select,
    ) -> ImageCheck | None:  # fmt: skip
        return None  # the check swaps images under the model; the direct fit has none

    def network_views(self, args: CalibrateOptions, image_size: tuple[int, int]) -> NetworkViews | None:
        return None

    def finish(self, out: Path, last: RoundOutcome, summary: CalibrationSummary) -> None:
        """The fit's per-axis confidence: a block of ``extrinsic.yaml``, a report section, printed lines."""
        append_to_outputs(out, last.direct.result)
        summary.direct_lines = confidence_lines(last.direct.result)


class ModelThenDirect:
    """``dxq+mi``: the model's rounds (and its image check and views), then one direct round."""

    name = "dxq+mi"

    def __init__(self, model: ModelMethod):
        self.model = model
        self.direct = DirectMethod()
        self.calibrator = model.calibrator
        self.rounds = model.rounds + self.direct.rounds

    def image_size(self, args: CalibrateOptions, source: Sequence, indices: Sequence[int]) -> tuple[int, int]:
        return self.model.image_size(args, source, indices)

    def fit_batches(self, args: CalibrateOptions, image_size: tuple[int, int], warn: Callable[[str], None]) -> None:
        self.model.fit_batches(args, image_size, warn)

    def image_check(
        self, args: CalibrateOptions, source: Sequence, start: StartFn, image_size: tuple[int, int],
        first: RoundOutcome, select: Select,
    ) -> ImageCheck | None:  # fmt: skip
        return self.model.image_check(args, source, start, image_size, first, select)

    def network_views(self, args: CalibrateOptions, image_size: tuple[int, int]) -> NetworkViews | None:
        return self.model.network_views(args, image_size)

    def finish(self, out: Path, last: RoundOutcome, summary: CalibrationSummary) -> None:
        self.direct.finish(out, last, summary)


def calibration_method(args: CalibrateOptions, device: torch.device) -> CalibrationMethod:
    """The method ``--method`` (default: ``dxq`` with ``--ckpt``, else ``mi``), its model loaded on ``device``.

    Raises:
        CalibrateError: a method that needs ``--ckpt`` without one, ``--flip_averaging`` or
            ``--precision bf16-mixed`` without a model, or a checkpoint that cannot be read (the message names it).
    """
    try:
        name = resolve_method(args.method, args.ckpt)
        if name == "mi":
            if args.flip_averaging is not None:
                raise CalibrateError("--flip_averaging: applies to the model, and --method mi uses none")
            if args.precision != "32-true":
                raise CalibrateError(f"--precision {args.precision}: applies to the model, and --method mi uses none")
            return DirectMethod()
        overrides = {} if args.flip_averaging is None else {"flip_averaging": args.flip_averaging}
        calibrator, checkpoint = load_model(args.ckpt, device, **overrides)
    except ValueError as err:
        raise CalibrateError(str(err)) from None
    model = ModelMethod(calibrator, checkpoint, device, args.iterations)
    return ModelThenDirect(model) if name == "dxq+mi" else model
