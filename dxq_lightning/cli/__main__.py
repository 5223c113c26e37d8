"""``python -m dxq_lightning.cli``: the ``dxq`` console script."""

from dxq_lightning.cli import main

raise SystemExit(main())
