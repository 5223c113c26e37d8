"""dxq-lightning: targetless, learned LiDAR-camera extrinsic calibration (DXQ-Net)."""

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
