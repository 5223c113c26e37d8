"""torchmetrics for evaluation: the paper's calibration errors and the uncertainty check.

Both metrics keep per-sample values in ``cat`` list states, so they are exact under DDP
(torchmetrics gathers and concatenates the states before ``compute``). Result names use
``_`` only: a "/" in a monitored name makes sub-folders in checkpoint file names (docs/design.md §7).
"""

from __future__ import annotations

from collections.abc import Mapping

import scipy.stats
import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from dxq_lightning.geometry import ERROR_KEYS, calibration_error

__all__ = [
    "STATS",
    "TABLE_KEYS",
    "CalibrationMetrics",
    "UncertaintyErrorCorrelation",
    "format_table",
    "median",
]

STATS = ("mean", "median", "std")
"""Statistics reported by :class:`CalibrationMetrics` for every error key."""

TABLE_KEYS = ("E_t", "E_x", "E_y", "E_z", "E_r", "E_roll", "E_pitch", "E_yaw")
"""Columns of the paper's Table 1: translation in cm, then rotation in degrees."""


def median(values: torch.Tensor) -> torch.Tensor:
    """True median of a 1-D tensor: the mean of the two middle values for an even count.

    ``torch.median`` returns the lower of the two; numpy averages them. We follow numpy.
    NaN for an empty tensor.
    """
    if values.numel() == 0:
        return values.new_full((), float("nan"))
    s = values.flatten().sort().values
    n = s.numel()
    return (s[(n - 1) // 2] + s[n // 2]) / 2


class CalibrationMetrics(Metric):
    """Per-frame calibration errors and their mean / median / std (the paper's Table 1).

    ``update(T_pred, T_gt)`` stores the per-frame values of
    :func:`~dxq_lightning.geometry.calibration_error` (computed in float64; translation in
    cm, rotation in degrees, the standard Z-Y-X pitch formula rather than the paper's
    misprint). ``compute()`` returns ``{f"{key}_{stat}"}`` for every key of
    :data:`~dxq_lightning.geometry.ERROR_KEYS` (Table 1's columns plus ``geodesic_deg``) and
    stat in ``mean``, ``median`` (the true median, see :func:`median`) and ``std`` (the
    population standard deviation, ``ddof=0`` like ``numpy.std``). Empty metrics give NaN.
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        for key in ERROR_KEYS:
            self.add_state(key, default=[], dist_reduce_fx="cat")

    def update(self, T_pred: torch.Tensor, T_gt: torch.Tensor) -> None:
        """Add frames.

        Args:
            T_pred: predicted extrinsics ``(B, 4, 4)``.
            T_gt: true extrinsics ``(B, 4, 4)``.
        """
        errors = calibration_error(T_pred.detach().to(torch.float64), T_gt.detach().to(torch.float64))
        for key in ERROR_KEYS:
            getattr(self, key).append(errors[key])

    def per_frame(self) -> dict[str, torch.Tensor]:
        """The per-frame values ``{key: (F,)}`` of every process, in update order (e.g. for a CSV).

        Under DDP the states of all ranks are gathered (rank 0's frames first), as ``compute``
        does; call it on every rank.
        """
        with self.sync_context(dist_sync_fn=self.dist_sync_fn, should_sync=self._to_sync):
            return self._local_per_frame()

    def _local_per_frame(self) -> dict[str, torch.Tensor]:
        out = {}
        for key in ERROR_KEYS:
            state = getattr(self, key)
            if isinstance(state, list) and not state:
                out[key] = torch.zeros(0, dtype=torch.float64, device=self.device)
            else:
                out[key] = dim_zero_cat(state).to(torch.float64)
        return out

    def compute(self) -> dict[str, torch.Tensor]:
        """``{f"{key}_{stat}": scalar tensor}`` (see the class docstring)."""
        out = {}
        for key, values in self._local_per_frame().items():  # compute() has synced the states already
            empty = values.numel() == 0
            nan = values.new_full((), float("nan"))
            out[f"{key}_mean"] = nan if empty else values.mean()
            out[f"{key}_median"] = median(values)
            out[f"{key}_std"] = nan if empty else values.std(correction=0)
        return out


def format_table(results_by_name: Mapping[str, Mapping[str, object]], decimals: int = 3) -> str:
    """Markdown table in the layout of the paper's Table 1.

    One block of rows (Mean, Median, Std) per named result, columns ``E_t E_x E_y E_z`` (cm)
    and ``E_r E_roll E_pitch E_yaw`` (deg).

    Args:
        results_by_name: e.g. ``{"initial": metrics_init.compute(), "calibrated": ...}``;
            each maps ``f"{key}_{stat}"`` to a number or a scalar tensor.
        decimals: digits after the decimal point.

    Returns:
        The table as a string (a markdown pipe table, readable as plain text).
    """
    header = (
        ["Result", "Stat"] + [f"{k} (cm)" for k in TABLE_KEYS[:4]] + [f"{k} (deg)" for k in TABLE_KEYS[4:]]
    )
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * 2 + "---:|" * len(TABLE_KEYS)]
    for name, results in results_by_name.items():
        for i, stat in enumerate(STATS):
            cells = []
            for key in TABLE_KEYS:
                name_key = f"{key}_{stat}"
                if name_key not in results:
                    raise KeyError(f"results_by_name[{name!r}] has no {name_key!r}")
                cells.append(f"{float(results[name_key]):.{decimals}f}")
            label = name if i == 0 else ""
            lines.append("| " + " | ".join([label, stat.capitalize()] + cells) + " |")
    return "\n".join(lines)


def _average_ranks(x: torch.Tensor) -> torch.Tensor:
    """Ranks 1..n with ties given their average rank (``scipy.stats.rankdata``'s default)."""
    order = torch.argsort(x, stable=True)
    _, inverse, counts = torch.unique_consecutive(x[order], return_inverse=True, return_counts=True)
    ends = torch.cumsum(counts, 0).to(torch.float64)
    avg = ends - (counts.to(torch.float64) - 1) / 2
    ranks = torch.empty_like(avg[inverse])
    ranks[order] = avg[inverse]
    return ranks


def _ols(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Slope, intercept and Pearson r of ``y ~ x`` (float64, NaN if degenerate)."""
    xm, ym = x.mean(), y.mean()
    dx, dy = x - xm, y - ym
    sxx, syy, sxy = (dx * dx).sum(), (dy * dy).sum(), (dx * dy).sum()
    slope = sxy / sxx
    r = (sxy / torch.sqrt(sxx * syy)).clamp(-1.0, 1.0)
    return slope, ym - slope * xm, r


class UncertaintyErrorCorrelation(Metric):
    """How well the predicted uncertainty tracks the flow error (the paper's Fig. 2 check).

    ``update(uncertainty, error)`` takes per-point pairs: a scalar uncertainty (e.g. the mean
    of the two ``sigma`` components at the point) and the flow error
    ``E_f = |F_N - F_gt|_2``. At most ``max_points_per_update`` pairs are kept per call,
    drawn without replacement by a generator seeded from ``(seed, call index)``: memory stays
    bounded and the result is reproducible. Non-finite pairs are dropped.

    ``compute()`` fits ``error = slope * uncertainty + intercept`` by ordinary least squares
    and returns ``slope``, ``intercept``, ``r2`` (on the raw points), ``p_value`` (two-sided
    t-test of the slope, ``n - 2`` degrees of freedom, as ``scipy.stats.linregress``),
    ``spearman`` (rank correlation, ties averaged), ``r2_binned`` (``r2`` of the fit through
    the means of ``num_bins`` equal-count uncertainty bins, deciles by default: the paper's
    R^2 = 0.774 is more plausible on such binned means than on raw points; it does not say)
    and ``n``. Fewer than 3 pairs give NaN.

    Args:
        max_points_per_update: subsampling bound per ``update``.
        num_bins: bins for ``r2_binned``.
        seed: subsampling seed.
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = True

    def __init__(
        self, max_points_per_update: int = 2000, num_bins: int = 10, seed: int = 0, **kwargs
    ) -> None:
        super().__init__(**kwargs)
        if max_points_per_update < 1 or num_bins < 2:
            raise ValueError(
                f"need max_points_per_update >= 1 and num_bins >= 2, got {max_points_per_update}, {num_bins}"
            )
        self.max_points_per_update = max_points_per_update
        self.num_bins = num_bins
        self.seed = seed
        self._calls = 0
        self.add_state("uncertainty", default=[], dist_reduce_fx="cat")
        self.add_state("error", default=[], dist_reduce_fx="cat")

    def update(self, uncertainty: torch.Tensor, error: torch.Tensor) -> None:
        """Add pairs.

        Args:
            uncertainty: ``(M,)`` per-point scalar uncertainty (any shape, flattened).
            error: ``(M,)`` per-point flow error, same number of elements.
        """
        u = uncertainty.detach().flatten()
        e = error.detach().flatten()
        if u.numel() != e.numel():
            raise ValueError(
                f"uncertainty and error must have as many elements, got {u.numel()} and {e.numel()}"
            )
        keep = torch.isfinite(u) & torch.isfinite(e)
        u, e = u[keep], e[keep]
        if u.numel() > self.max_points_per_update:
            generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self._calls)
            idx = torch.randperm(u.numel(), generator=generator)[: self.max_points_per_update]
            idx = idx.sort().values.to(u.device)
            u, e = u[idx], e[idx]
        self._calls += 1
        self.uncertainty.append(u.to(torch.float32))
        self.error.append(e.to(torch.float32))

    def reset(self) -> None:
        super().reset()
        self._calls = 0

    def samples(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The kept ``(uncertainty, error)`` pairs of every process, float64 (e.g. for a scatter plot)."""
        with self.sync_context(dist_sync_fn=self.dist_sync_fn, should_sync=self._to_sync):
            return self._values()

    def _values(self) -> tuple[torch.Tensor, torch.Tensor]:
        if isinstance(self.uncertainty, list) and not self.uncertainty:
            empty = torch.zeros(0, dtype=torch.float64, device=self.device)
            return empty, empty
        return dim_zero_cat(self.uncertainty).to(torch.float64), dim_zero_cat(self.error).to(torch.float64)

    def binned(self, num_bins: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Equal-count bins of the uncertainty.

        Args:
            num_bins: number of bins (default: the metric's ``num_bins``), at most ``n``.

        Returns:
            ``(centres, mean_error)``, each ``(num_bins,)``: the mean uncertainty and the
            mean error of every bin, in increasing uncertainty.
        """
        u, e = self._values()
        num_bins = min(num_bins or self.num_bins, u.numel())
        if num_bins == 0:
            return u, e
        order = torch.argsort(u, stable=True)
        centres = torch.stack([c.mean() for c in torch.tensor_split(u[order], num_bins)])
        means = torch.stack([c.mean() for c in torch.tensor_split(e[order], num_bins)])
        return centres, means

    def compute(self) -> dict[str, torch.Tensor]:
        """``slope, intercept, r2, r2_binned, p_value, spearman, n`` (see the class docstring)."""
        u, e = self._values()
        n = u.numel()
        nan = torch.tensor(float("nan"), dtype=torch.float64, device=u.device)
        out = dict.fromkeys(("slope", "intercept", "r2", "r2_binned", "p_value", "spearman"), nan)
        out["n"] = torch.tensor(n, device=u.device)
        if n < 3:
            return out
        slope, intercept, r = _ols(u, e)
        r2 = r * r
        dof = n - 2
        if torch.isfinite(r):
            t = (r * torch.sqrt(dof / (1.0 - r2).clamp(min=1e-300))).abs().item()
            p_value = torch.tensor(2.0 * scipy.stats.t.sf(t, dof), dtype=torch.float64, device=u.device)
        else:
            p_value = nan
        _, _, rho = _ols(_average_ranks(u), _average_ranks(e))
        centres, means = self.binned()
        r2_binned = _ols(centres, means)[2] ** 2 if centres.numel() >= 3 else nan
        out.update(
            slope=slope, intercept=intercept, r2=r2, r2_binned=r2_binned, p_value=p_value, spearman=rho
        )
        return out
