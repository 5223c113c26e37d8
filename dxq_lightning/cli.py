"""The ``dxq`` command line.

Sub-commands:
    make-synthetic   write a procedural street-scene dataset in the KITTI object layout
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dxq`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "make-synthetic":
        from dxq_lightning.data.synthetic.cli import make_synthetic_main

        return make_synthetic_main(argv[1:])
    sys.stderr.write(
        "usage: dxq make-synthetic --out DIR [--frames N] [--seed S] [--image-size H W]\n"
    )
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
