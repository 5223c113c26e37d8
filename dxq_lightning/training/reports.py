"""Test reports: paper-format tables, per-frame CSV, uncertainty fit (the training panel is in ``probes``)."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dxq_lightning.geometry import ERROR_KEYS
from dxq_lightning.training.metrics import format_table

DIAGNOSTIC_COLUMNS = ("rms_px", "effective_points", "ok")


@dataclass
class TestReport:
    """What ``dxq test`` shows and writes.

    Attributes:
        initial_stats, calibrated_stats: mean/median/std of every error column
            (``{"E_t_mean": ..., ...}``) for the miscalibrated and the calibrated extrinsics.
        initial, calibrated: per-frame errors keyed by :data:`~dxq_lightning.geometry.ERROR_KEYS`.
        uncertainty_fit: the uncertainty-vs-flow-error fit (slope, r2, p_value, spearman, ...).
        index: ``(M,)`` dataset index of every frame, in the order of the per-frame values.
        frame_ids: frame id of every frame (or None).
        diagnostics: ``(M, 3)`` pose-layer diagnostics, columns :data:`DIAGNOSTIC_COLUMNS`.
        uncertainty_samples: the ``(uncertainty, flow error)`` point pairs behind the fit.
    """

    initial_stats: dict[str, torch.Tensor]
    calibrated_stats: dict[str, torch.Tensor]
    initial: dict[str, torch.Tensor]
    calibrated: dict[str, torch.Tensor]
    uncertainty_fit: dict[str, Any]
    index: torch.Tensor
    frame_ids: list[str] | None
    diagnostics: torch.Tensor
    uncertainty_samples: tuple[torch.Tensor, torch.Tensor] | None = None

    def render(self) -> str:
        """The paper's Table 1 for the initial and the calibrated extrinsics, plus the fit."""
        table = format_table({"initial": self.initial_stats, "calibrated": self.calibrated_stats})
        fit = self.uncertainty_fit
        fit_line = (
            f"uncertainty vs flow error: slope {_num(fit.get('slope'))}, R^2 {_num(fit.get('r2'))} "
            f"(binned {_num(fit.get('r2_binned'))}), p {_num(fit.get('p_value'), '.2e')}, "
            f"Spearman {_num(fit.get('spearman'))}, n = {int(_num_value(fit.get('n')) or 0)} points"
        )
        return f"{table}\n\n{fit_line}\nframes: {len(self.index)}"

    def write(self, out_dir: str | Path) -> list[Path]:
        """Write ``test_results.md``, ``test_frames.csv`` and ``uncertainty_fit.json`` to ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        results = out / "test_results.md"
        results.write_text("# Test results\n\n" + self.render() + "\n")
        frames = out / "test_frames.csv"
        with frames.open("w", newline="") as f:
            writer = csv.writer(f)
            header = ["index", "frame_id"]
            header += [f"initial_{k}" for k in ERROR_KEYS] + [f"calibrated_{k}" for k in ERROR_KEYS]
            writer.writerow(header + list(DIAGNOSTIC_COLUMNS))
            for row in range(len(self.index)):
                i = int(self.index[row])
                fid = self.frame_ids[row] if self.frame_ids is not None else ""
                values = [float(self.initial[k][row]) for k in ERROR_KEYS]
                values += [float(self.calibrated[k][row]) for k in ERROR_KEYS]
                values += [float(v) for v in self.diagnostics[row]]
                writer.writerow([i, fid] + [f"{v:.6g}" for v in values])
        fit = out / "uncertainty_fit.json"
        fit.write_text(
            json.dumps({k: _num_value(v) for k, v in self.uncertainty_fit.items()}, indent=2) + "\n"
        )
        return [results, frames, fit]


def _num_value(v: Any) -> float | None:
    if v is None:
        return None
    if isinstance(v, torch.Tensor):
        v = v.item() if v.numel() == 1 else v.tolist()
    return v if not isinstance(v, float) or math.isfinite(v) else None


def _num(v: Any, fmt: str = ".3f") -> str:
    value = _num_value(v)
    return "n/a" if value is None or isinstance(value, list) else format(value, fmt)
