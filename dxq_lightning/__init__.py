"""dxq-lightning: targetless, learned LiDAR-camera extrinsic calibration (DXQ-Net).

The Python twin of ``dxq calibrate``::

    from dxq_lightning import calibrate
    run = calibrate("data/kitti_raw", "calib_out", "checkpoints/dxq_small_anyrig.ckpt", frames=20)
    run.extrinsic, run.verdict, run.uncertainty_95  # (4, 4); ok / uncertain / failed; 95 % half-widths

Exported (each imported on first use, so ``import dxq_lightning`` stays light):
:func:`calibrate` (same options and defaults as ``dxq calibrate``) and its result
:class:`CalibrationRun` and settings :class:`CalibrateOptions`; :class:`DXQCalibrator` (the
model, image and scan to extrinsic), its :class:`CalibratorSettings` and per-batch
:class:`CalibrationResult`, :func:`load_model` (a checkpoint to a calibrator); :func:`load_frames`
(a rig or KITTI folder's frames), :class:`Frame`, :func:`read_extrinsic`; the errors
:class:`CalibrateError` (a bad option) and :class:`DataError` (a bad file, named).
"""

__version__ = "0.1.0"


def lazy_exports(package: str, homes: dict[str, str]):
    """``(__getattr__, __dir__)`` for a package whose exported names load on first use (PEP 562).

    Args:
        package: the package's ``__name__``.
        homes: exported name -> the module that defines it.
    """
    import importlib
    import sys

    def __getattr__(name: str):
        home = homes.get(name)
        if home is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(home), name)
        setattr(sys.modules[package], name, value)  # later look-ups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(sys.modules[package]), *homes})

    return __getattr__, __dir__


_HOMES = {
    "calibrate": "dxq_lightning.calibration",
    "CalibrateOptions": "dxq_lightning.calibration",
    "CalibrationRun": "dxq_lightning.calibration",
    "CalibrateError": "dxq_lightning.calibration",
    "load_model": "dxq_lightning.calibration",
    "read_extrinsic": "dxq_lightning.calibration",
    "DXQCalibrator": "dxq_lightning.model",
    "CalibratorSettings": "dxq_lightning.model",
    "CalibrationResult": "dxq_lightning.model",
    "load_frames": "dxq_lightning.frames",
    "Frame": "dxq_lightning.data.frame",
    "DataError": "dxq_lightning.data.errors",
}

__all__ = sorted(_HOMES)

__getattr__, __dir__ = lazy_exports(__name__, _HOMES)
