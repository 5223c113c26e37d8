"""Plot the learning curves of one or more training stages from their CSV logs.

Each stage of the recipe (checkpoints/README.md) logs to ``<run>/csv/version_*/metrics.csv``.
Stages are laid end to end on one step axis, in the order given::

    python experiments/plot_learning_curves.py \
        runs/recipe/stage1/csv/version_0/metrics.csv runs/recipe/stage2/csv/version_0/metrics.csv \
        --out checkpoints/learning_curves.png

Panels: the encoders' correlation-peak error per axis (``val_match_*``), the network's flow
error and correlation per axis (``val_flow_*``), and the validation pose errors (yaw, rotation,
translation). Prints the last validation row of each stage.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

PANELS = (
    ("encoder match error [px]", ("val_match_u_err", "val_match_v_err")),
    ("flow error at the points [px]", ("val_flow_u_err", "val_flow_v_err")),
    ("flow correlation with the truth", ("val_flow_u_corr", "val_flow_v_corr")),
    ("rotation error [deg]", ("val_E_r_mean", "val_E_yaw_mean", "val_E_roll_mean", "val_E_pitch_mean")),
    ("translation error [cm]", ("val_E_t_mean",)),
    ("training loss", ("train_loss",)),
)


def read_rows(path: Path) -> list[dict[str, float]]:
    """The rows of a Lightning CSV log as floats (empty cells dropped)."""
    rows = []
    with path.open() as f:
        for row in csv.DictReader(f):
            rows.append({k: float(v) for k, v in row.items() if v not in ("", None)})
    return rows


def series(rows: list[dict[str, float]], key: str, offset: int) -> tuple[list[float], list[float]]:
    points = [(r["step"] + offset, r[key]) for r in rows if key in r and math.isfinite(r[key])]
    return [p[0] for p in points], [p[1] for p in points]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("csv", nargs="+", type=Path, help="metrics.csv of each stage, in order")
    parser.add_argument("--out", type=Path, default=Path("learning_curves.png"))
    parser.add_argument("--labels", nargs="*", help="a name per stage (default: stage1, stage2, ...)")
    args = parser.parse_args(argv)
    missing = [str(p) for p in args.csv if not p.is_file()]
    if missing:
        parser.error(f"no such CSV log: {', '.join(missing)}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = args.labels or [f"stage{i + 1}" for i in range(len(args.csv))]
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    offset, boundaries = 0, []
    for path, label in zip(args.csv, labels):
        rows = read_rows(path)
        if not rows:
            continue
        for ax, (title, keys) in zip(axes.flat, PANELS):
            for key in keys:
                x, y = series(rows, key, offset)
                if x:
                    ax.plot(x, y, ".-" if key.startswith("val") else "-", ms=3, lw=1,
                            label=key.replace("val_", ""), color=f"C{keys.index(key)}")
            ax.set_title(title)
        last = [r for r in rows if "val_E_r_mean" in r]
        if last:
            shown = {k: round(v, 3) for k, v in last[-1].items() if k.startswith(("val_match", "val_flow", "val_E"))
                     and k.endswith(("err", "corr", "_mean"))}
            print(f"{label} ({path}): last validation at step {int(last[-1]['step']) + offset}: {shown}")
        offset += int(max(r["step"] for r in rows)) + 1
        boundaries.append(offset)
    for ax in axes.flat:
        handles, names = ax.get_legend_handles_labels()
        unique = dict(zip(names, handles))
        ax.legend(unique.values(), unique.keys(), fontsize=7)
        for b in boundaries[:-1]:
            ax.axvline(b, color="grey", lw=0.8, ls="--")
        ax.set_xlabel("optimizer step (all stages)")
        ax.grid(alpha=0.3)
    fig.suptitle(" | ".join(labels) + " (dashed: stage boundaries)")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
