"""The floating-point types a release checkpoint may store its weights in.

Kept free of torch, so that the command-line parser and the recipe runner can check a name
without importing it; :mod:`dxq_lightning.training.checkpoints` maps the names to torch dtypes.
"""

RELEASE_WEIGHT_DTYPES = ("float32", "float16")
"""``float32``: the weights as trained; ``float16``: rounded to half precision (half the file)."""
