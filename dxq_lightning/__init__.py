"""dxq-lightning: targetless, learned LiDAR-camera extrinsic calibration (DXQ-Net)."""

__version__ = "0.1.0"
