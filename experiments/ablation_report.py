"""The report of ``ablation_cpu.py``: the markdown tables (mean, median and std of E_t and E_r per
test set and variant, with the uncertainty fit) and the plots (error CDFs, uncertainty vs flow error).

Imported by ``ablation_cpu.py`` from its own folder (``experiments/`` is not a package).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def stats(values: list[float]) -> tuple[float, float, float]:
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(np.median(a)), float(a.std())


def markdown(results: dict, meta: dict) -> str:
    lines = [
        f"Command: `{meta['command']}`  ",
        (
            f"Machine: {meta['machine']}. Date: {meta['date']}. Training: {meta['steps']} steps per variant "
            f"({meta['seconds_per_step']:.2f} s/step for the full model measured before the run, budget "
            f"{meta['budget_minutes']} min), batch {meta['batch_size']}, {meta['image_size'][0]}x{meta['image_size'][1]}, "
            f"{meta['iterations']} GRU iterations, lr {meta['lr']}, {meta['train_frames']} synthetic training frames"
            f"{' + KITTI raw frames 0-9' if meta['real_train'] else ''}; beta-NLL {meta['nll_beta']:g}, pose prior {meta['pose_prior']:g}. Wall time {meta['wall_minutes']:.0f} min."
        ),
        "",
    ]
    for name, per_variant in results.items():
        first = next(iter(per_variant.values()))
        lines += [
            f"### {name} ({first['frames']} test samples)",
            "",
            "| model | E_t mean | E_t median | E_t std | E_r mean | E_r median | E_r std | R² (binned) | Spearman | p |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        t, r = stats(first["initial"]["E_t"]), stats(first["initial"]["E_r"])
        lines.append(
            f"| initial | {t[0]:.2f} | {t[1]:.2f} | {t[2]:.2f} | {r[0]:.3f} | {r[1]:.3f} | {r[2]:.3f} | | | |"
        )
        for res in per_variant.values():
            t, r = stats(res["calibrated"]["E_t"]), stats(res["calibrated"]["E_r"])
            f = res["fit"]
            fit_cells = (
                f"{f['r2']:.3f} ({f['r2_binned']:.3f}) | {f['spearman']:.3f} | {f['p_value']:.1e}"
                if res.get("has_uncertainty")
                else "— | — | —"
            )
            lines.append(
                f"| {res['label']} | {t[0]:.2f} | {t[1]:.2f} | {t[2]:.2f} | {r[0]:.3f} | {r[1]:.3f} | {r[2]:.3f} | {fit_cells} |"
            )
        lines.append("")
    lines.append(
        "E_t in cm, E_r in degrees (the paper's definitions). R², Spearman and p: the "
        "uncertainty-vs-flow-error fit on the test points (only meaningful for the model with uncertainty)."
    )
    return "\n".join(lines)


def plots(results: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, axes = plt.subplots(2, len(results), figsize=(4.2 * len(results), 6.5), squeeze=False)
    for col, (name, per_variant) in enumerate(results.items()):
        for row, key in enumerate(("E_r", "E_t")):
            ax = axes[row, col]
            first = next(iter(per_variant.values()))
            curves = [("initial", first["initial"][key])] + [
                (r["label"], r["calibrated"][key]) for r in per_variant.values()
            ]
            for label, values in curves:
                v = np.sort(np.asarray(values))
                ax.step(
                    np.r_[v[0], v], np.r_[0.0, np.arange(1, len(v) + 1) / len(v)], where="post", label=label
                )
            ax.set_xlabel(f"{key} ({'deg' if key == 'E_r' else 'cm'})")
            ax.set_ylabel("fraction of test samples")
            ax.set_title(name, fontsize=9)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[0, -1].legend(fontsize=7)  # the fine-tuning panel has its own curves
    fig.tight_layout()
    paths.append(out / "ablation_error_cdf.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.6), squeeze=False)
    for col, (name, per_variant) in enumerate(results.items()):
        ax = axes[0, col]
        key = next((k for k in per_variant if k.startswith("full")), None)
        if key is None:
            continue
        res = per_variant[key]
        u, e = (np.asarray(x) for x in res["samples"])
        if len(u) > 3:
            ax.scatter(u, e, s=2, alpha=0.25)
            slope, intercept = res["fit"]["slope"], res["fit"]["intercept"]
            xs = np.linspace(np.percentile(u, 1), np.percentile(u, 99), 50)
            ax.plot(xs, slope * xs + intercept, "r-", label=f"OLS, R²={res['fit']['r2']:.2f}")
            ax.set_xlim(xs[0], xs[-1])
            ax.set_ylim(0, np.percentile(e, 99))
            ax.legend(fontsize=7)
        ax.set_xlabel("predicted uncertainty sigma (px)")
        ax.set_ylabel("flow error |F_N - F_gt| (px)")
        ax.set_title(f"{name}\n{res['label']}", fontsize=8)
    fig.tight_layout()
    paths.append(out / "ablation_uncertainty_scatter.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
