"""Evaluation baselines: classic, non-learned scores of a candidate extrinsic.

Nothing in the training or calibration path imports this package; tests and benchmarks
use it to check a reader's geometry and to compare against the learned method.
"""
