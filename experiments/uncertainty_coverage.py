"""Does ``dxq calibrate``'s 95 % half-width hold the truth, and is ``ok`` ever wrong? Coverage on held-out cases.

Every case is one full ``calibrate()`` run (the library call behind ``dxq calibrate``, every check on)
from a start drawn uniformly per axis in +-10 cm / +-5 deg, on one of:

- **synthetic** rigs written to a temporary KITTI-object folder: 2-20 frames of the KITTI-like rig
  (``rig_rotation_deg`` 0, the nominal rig, or 0.6, the generator's default: the rig turned by a draw of
  0.6 deg per axis, one rig shared by all the case's frames), or single frames of a KITTI-like rig turned
  by up to 4 deg or of a randomized camera / LiDAR / mount (``rig="random"``); scene seeds 900000 + 1000 *
  seed + case, used nowhere else. ``--per-frame-rigs`` gives every frame of a 0.6 case its own draw
  instead (how seeds 4 and 5 were run): such a case has no one true extrinsic, and its errors, averaged
  over the frames' own truths, include their spread (about 0.5 deg per axis), which no half-width of one
  extrinsic claims to cover;
- the **real** sample frames: KITTI raw, KITTI-360, KITTI object (1-8 frames spread over the set).

Methods: ``dxq`` (the shipped model, ``--rounds`` refinement rounds) and ``mi``. A case's errors are
``dxq calibrate``'s: the result against every frame's own truth, averaged (synthetic frames move the
camera centre by N(0, 1.5 cm) per frame; KITTI object frames come from different drives). Per axis (x,
y, z in cm; roll, pitch, yaw in deg) a case is covered when its error is within its half-width; the goals are
>= 90 % covered per axis and at most 2 % of the ``ok`` cases with ``E_r > 1 deg`` or ``E_t > 5 cm``.
Writes ``cases.csv``, ``summary.md`` and ``reliability.png`` (half-width against error) into ``--out``.
``cases.csv`` gets a row as each case ends; a run again into the same ``--out`` keeps its rows and runs only
the cases it lacks (the same seed, case, data, frames, method and start), so an interrupted run continues.

    python experiments/uncertainty_coverage.py --cases 100 --seed 2 --out experiments/results/uncertainty_coverage
        [--data-root DATA] [--ckpt checkpoints/dxq_small_synthetic.ckpt] [--rounds 1] [--threads 1] [--shard K N]
        [--network-input quarter|model] [--per-frame-rigs]
    python experiments/uncertainty_coverage.py --tiny --out coverage_tiny     # 3 small synthetic cases, seconds

Develop the rules on one ``--seed`` and report another: the cases of different seeds do not overlap.
"""

from __future__ import annotations

import argparse
import csv
import os
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
AXES = ("x_cm", "y_cm", "z_cm", "roll_deg", "pitch_deg", "yaw_deg")
ERRORS = ("E_x", "E_y", "E_z", "E_roll", "E_pitch", "E_yaw")
REAL = {  # name: (folder under --data-root, calibrate() options, frames available)
    "kitti_raw": ("kitti_raw", {"kind": "kitti_raw", "date": "2011_09_26", "drive": "unknown"}),
    "kitti360": ("kitti360", {"kind": "kitti360", "sequence": ["2013_05_28_drive_unknown_sync"]}),
    "kitti_object": ("kitti_object", {"kind": "kitti_object", "split": "training"}),
}
SYNTHETIC_SIZE = (128, 416)
TINY_SIZE = (64, 208)
REAL_SIZE = (128, 416)
"""Network input for the real frames with ``--network-input quarter``: a quarter of the training size's
pixels (CPU time); the model is fully convolutional, and a harder input is a fair test of the uncertainty."""
MODEL_SIZE = (256, 832)
"""With ``--network-input model``: the synthetic KITTI-like frames are rendered at the shipped models'
training size, randomized rigs at its pixel budget (each camera at its own aspect), and no ``image_size``
is passed to ``calibrate()``, so the network sees what ``dxq calibrate`` gives it by default."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", type=int, default=100, help="number of cases (default: 100)")
    p.add_argument("--seed", type=int, default=2, help="seed of the cases (develop on one, report another)")
    p.add_argument("--out", type=Path, default=REPO / "experiments" / "results" / "uncertainty_coverage")
    p.add_argument("--data-root", default=os.environ.get("DXQ_DATA_ROOT", str(REPO.parent / "shared" / "data")),
                   help="folder holding kitti_raw/, kitti360/, kitti_object/ (default: $DXQ_DATA_ROOT, else "
                   "../shared/data); without it, synthetic cases only")  # fmt: skip
    p.add_argument("--ckpt", type=Path, default=REPO / "checkpoints" / "dxq_small_synthetic.ckpt")
    p.add_argument("--rounds", type=int, default=1, help="the model's refinement rounds (default: 1, CPU time)")
    p.add_argument("--methods", nargs="+", choices=("dxq", "mi", "dxq+mi"), default=["dxq", "mi"])
    p.add_argument("--per-frame-rigs", action="store_true",
                   help="every frame of a multi-frame synthetic case draws its own rig rotation (seeds 4 and 5)")
    p.add_argument("--network-input", choices=("quarter", "model"), default="quarter",
                   help="the model's input: 'quarter' (128 x 416 and its pixel count, CPU time; the default) or "
                   "'model' (the size dxq calibrate chooses from the checkpoint: its training pixel budget)")  # fmt: skip
    p.add_argument("--real-share", type=float, default=0.4, help="fraction of cases on the real frames")
    p.add_argument("--tiny", action="store_true", help="3 synthetic cases at 64 x 208 (the test suite's mode)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--shard", type=int, nargs=2, metavar=("K", "N"),
                   help="run only the cases i with i %% N == K: N processes share a seed, each into its own --out "
                   "(join their cases.csv and summarise them with --from-csv)")  # fmt: skip
    p.add_argument("--from-csv", type=Path, help="summarise the rows of an earlier (maybe interrupted) run's "
                   "cases.csv into --out instead of running cases")  # fmt: skip
    args = p.parse_args(argv)
    if args.cases < 1 or args.rounds < 1 or not 0 <= args.real_share <= 1:
        p.error("--cases and --rounds must be >= 1, --real-share within [0, 1]")
    if args.shard is not None and not 0 <= args.shard[0] < args.shard[1]:
        p.error(f"--shard {args.shard[0]} {args.shard[1]}: need 0 <= K < N")
    if args.tiny:
        args.cases, args.real_share = 3, 0.0
    return args


def shard_cases(cases: list[dict], shard: tuple[int, int] | None) -> list[dict]:
    """The cases of shard ``(K, N)``: every N-th from the K-th (None: all)."""
    if shard is None:
        return cases
    k, n = shard
    return [c for i, c in enumerate(cases) if i % n == k]


def draw_cases(args, real_available: bool) -> list[dict]:
    """The cases of ``--seed``: data, frames, rig, method and the start's perturbation."""
    import numpy as np

    rng = np.random.default_rng(args.seed)
    cases = []
    for c in range(args.cases):
        method = args.methods[c % len(args.methods)] if args.tiny else str(rng.choice(args.methods))
        perturb = [*rng.uniform(-0.10, 0.10, 3), *rng.uniform(-5.0, 5.0, 3)]
        case = {"case": c, "method": method, "perturb": [round(float(v), 6) for v in perturb]}
        if real_available and rng.uniform() < args.real_share:
            case |= {"data": str(rng.choice(list(REAL))), "frames": int(rng.integers(1, 9)), "rig": "real"}
        elif args.tiny:
            case |= {"data": "synthetic", "frames": c + 1, "rig": "kitti", "rig_rotation_deg": 0.0}
        else:
            frames = int(np.clip(round(float(np.exp(rng.uniform(0, np.log(20))))), 1, 20))
            if frames == 1:
                rig = str(rng.choice(["kitti", "random"]))
                case |= {"data": "synthetic", "frames": 1, "rig": rig,
                         "rig_rotation_deg": round(float(rng.uniform(0, 4.0)), 3) if rig == "kitti" else 0.6}  # fmt: skip
            else:
                case |= {"data": "synthetic", "frames": frames, "rig": "kitti",
                         "rig_rotation_deg": float(rng.choice([0.0, 0.6]))}  # fmt: skip
        case["scene_seed"] = 900000 + 1000 * args.seed + c
        cases.append(case)
    return cases


def synthetic_folder(case: dict, size, work: Path, shared_rig: bool = True) -> Path:
    """The case's synthetic frames in the KITTI object layout; the folder ``calibrate()`` reads.
    ``shared_rig``: all frames have one rig (a real rig's calibration), else each its own draw."""
    from dxq_lightning.data.synthetic import SyntheticScenes, write_kitti_object

    options = {"rig": case["rig"], "rig_rotation_deg": case["rig_rotation_deg"], "shared_rig": shared_rig}
    if case["rig"] == "random":
        options["pixel_budget"] = size[0] * size[1]
    scenes = SyntheticScenes(case["frames"], seed=case["scene_seed"], image_size=size, scan="fov", **options)
    return write_kitti_object([scenes[i] for i in range(len(scenes))], work / f"case{case['case']}").parent


def run_case(case: dict, args, ckpt: Path, work: Path) -> dict:
    """One ``calibrate()`` run; the case's row (verdict, reasons, half-widths, errors, covered per axis)."""
    from dxq_lightning.calibration import calibrate
    from dxq_lightning.calibration.errors import CalibrateError
    from dxq_lightning.data.errors import DataError

    at_model_size = args.network_input == "model" and not args.tiny
    size = TINY_SIZE if args.tiny else MODEL_SIZE if at_model_size else SYNTHETIC_SIZE
    if case["data"] == "synthetic":
        data, options = synthetic_folder(case, size, work, not args.per_frame_rigs), {"kind": "kitti_object"}
        if case["rig"] == "random":  # the network sees the drawn camera's whole image at its own aspect
            from dxq_lightning.data.kitti import KittiObject

            size = KittiObject(data, "training")[0].image_size
            size = (size[0] // 8 * 8, size[1] // 8 * 8)
    else:
        folder, options = REAL[case["data"]]
        data, size = Path(args.data_root) / folder, REAL_SIZE
    options = dict(options, frames=case["frames"], perturb=case["perturb"], overlays=0, progress=False,
                   max_points=20000 if args.tiny else None, min_points=200)  # fmt: skip
    if case["method"] != "mi" and not at_model_size:
        options["image_size"] = size
    t0 = time.perf_counter()
    row = {"seed": args.seed} | {k: case[k] for k in ("case", "data", "rig", "frames", "method")} | {
        "rig_rotation_deg": case.get("rig_rotation_deg", ""), "perturb": " ".join(f"{v:g}" for v in case["perturb"]),
    }  # fmt: skip
    try:
        run = calibrate(data, work / f"out{case['case']}", ckpt if case["method"] != "mi" else None,
                        method=case["method"], warn=lambda _: None, **options)  # fmt: skip
    except (CalibrateError, DataError) as err:
        return row | {"verdict": "error", "reasons": str(err)[:200], "seconds": time.perf_counter() - t0}
    q, errors = run.quality, run.summary["final_errors"]
    row |= {"verdict": q["verdict"], "reasons": " ".join(r["code"] for r in q["reasons"]),
            "E_t": errors["E_t"], "E_r": errors["E_r"], "start_E_t": run.summary["initial_errors"]["E_t"],
            "start_E_r": run.summary["initial_errors"]["E_r"], "seconds": time.perf_counter() - t0}  # fmt: skip
    for axis, error in zip(AXES, ERRORS):
        half = q["uncertainty_95"][axis]
        row |= {f"u_{axis}": half, f"e_{axis}": errors[error], f"covered_{axis}": int(errors[error] <= half)}
    check = getattr(run.summary, "image_check", None)  # the image-swap check: change / correction, first pass
    if check and check.get("frames", 0) >= 2:
        for part, unit in (("rotation", "deg"), ("translation", "cm")):
            fix = check[f"{part}_correction_{unit}"]
            row[f"swap_{part}_ratio"] = check[f"{part}_change_{unit}"] / fix if fix > 0 else float("nan")
    # each piece of evidence's half-width before combining (extrinsic.yaml's quality_evidence.components_95)
    evidence = getattr(run.summary, "quality_evidence", None) or {}
    for name, halves in evidence.get("components_95", {}).items():
        row |= {f"c_{name}_{axis}": halves[axis] for axis in AXES}
    return row


def summarise(rows: list[dict]) -> tuple[dict, list[str]]:
    """The figures (coverage per axis, wrong ``ok`` fraction, verdict counts) and their markdown lines."""
    import numpy as np

    done = [r for r in rows if r["verdict"] != "error"]
    ok = [r for r in done if r["verdict"] == "ok"]
    wrong_ok = [r for r in ok if r["E_r"] > 1.0 or r["E_t"] > 5.0]
    figures = {
        "cases": len(rows), "errors": len(rows) - len(done),
        "coverage": {a: float(np.mean([r[f"covered_{a}"] for r in done])) if done else float("nan") for a in AXES},
        "verdicts": {v: sum(r["verdict"] == v for r in rows) for v in ("ok", "uncertain", "failed", "error")},
        "ok_wrong_fraction": len(wrong_ok) / len(ok) if ok else 0.0, "ok_wrong": len(wrong_ok),
    }  # fmt: skip
    lines = [f"{len(rows)} cases ({figures['errors']} stopped with an error); verdicts: "
             + ", ".join(f"{v} {n}" for v, n in figures["verdicts"].items()), "",
             "| group | cases | " + " | ".join(AXES) + " |", "|---|---:|" + "---:|" * len(AXES)]  # fmt: skip
    groups = [("all", done)] + [(f"{k} / {m}", [r for r in done if r["data"] == k and r["method"] == m])
                                for k in ("synthetic", *REAL) for m in ("dxq", "mi", "dxq+mi")]  # fmt: skip
    for name, group in groups:
        if group:
            cells = " | ".join(f"{np.mean([r[f'covered_{a}'] for r in group]):.0%}" for a in AXES)
            lines.append(f"| {name} | {len(group)} | {cells} |")
    lines += ["", f"`ok` cases with E_r > 1 deg or E_t > 5 cm: {len(wrong_ok)} of {len(ok)} "
              f"({figures['ok_wrong_fraction']:.1%}; goal <= 2 %)", "",
              "| verdict | cases | median E_t (cm) | median E_r (deg) | median half-width x / roll |",
              "|---|---:|---:|---:|---:|"]  # fmt: skip
    for v in ("ok", "uncertain", "failed"):
        group = [r for r in done if r["verdict"] == v]
        if group:
            lines.append(f"| {v} | {len(group)} | {np.median([r['E_t'] for r in group]):.2f} | "
                         f"{np.median([r['E_r'] for r in group]):.2f} | {np.median([r['u_x_cm'] for r in group]):.1f} cm / "
                         f"{np.median([r['u_roll_deg'] for r in group]):.2f} deg |")  # fmt: skip
    return figures, lines


def reliability_plot(rows: list[dict], path: Path) -> None:
    """Predicted 95 % half-width against the observed error, per axis kind (log-log, the diagonal drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [r for r in rows if r["verdict"] != "error"]
    colours = {"ok": "tab:green", "uncertain": "tab:orange", "failed": "tab:red"}
    fig, panels = plt.subplots(1, 2, figsize=(11, 4.8))
    for panel, axes, unit in ((panels[0], AXES[:3], "cm"), (panels[1], AXES[3:], "deg")):
        values = [max(r[f"{k}_{a}"], 1e-3) for r in done for a in axes for k in ("u", "e")] or [1e-3, 1.0]
        low, high = 0.5 * min(values), 2.0 * max(values)
        for verdict, colour in colours.items():
            u = [max(r[f"u_{a}"], 1e-3) for r in done if r["verdict"] == verdict for a in axes]
            e = [max(r[f"e_{a}"], 1e-3) for r in done if r["verdict"] == verdict for a in axes]
            if u:
                panel.scatter(u, e, s=12, alpha=0.6, color=colour, label=f"{verdict} ({len(u) // 3} cases)")
        panel.plot([low, high], [low, high], "k--", lw=1, label="error = half-width")
        panel.set(xscale="log", yscale="log", xlabel=f"predicted 95 % half-width ({unit})",
                  ylabel=f"observed error ({unit})", title=f"{', '.join(axes)}: covered below the diagonal")  # fmt: skip
        panel.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_csv(path: Path, rows: list[dict]) -> None:
    """Every case so far (rewritten after each, so an interrupted run keeps its rows)."""
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)


def read_rows(path: Path) -> list[dict]:
    """``cases.csv`` rows with their numbers as numbers."""
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for key, value in row.items():
            if key.startswith(("u_", "e_", "c_", "swap_", "covered_", "E_", "start_E_")) or key in ("case", "frames", "seconds"):
                row[key] = float(value) if value != "" else float("nan")
    return rows


def case_key(row: dict) -> tuple:
    """What identifies a case in ``cases.csv`` (a drawn case or a row read back): seed, case, data, frames,
    method and the start's perturbation."""
    perturb = row["perturb"] if isinstance(row["perturb"], str) else " ".join(f"{v:g}" for v in row["perturb"])
    return (str(int(float(row["seed"]))), str(int(float(row["case"]))), str(row["data"]),
            str(int(float(row["frames"]))), str(row["method"]), perturb)  # fmt: skip


def report(rows: list[dict], out: Path, command: str) -> dict:
    """``summary.md`` and ``reliability.png`` in ``out``; the figures."""
    figures, lines = summarise(rows)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text(f"`{command}`\n\n" + "\n".join(lines) + "\n")
    reliability_plot(rows, out / "reliability.png")
    print("\n".join(lines))
    return figures


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.from_csv is not None:
        rows = read_rows(args.from_csv)
        seeds = sorted({str(r["seed"]) for r in rows if r.get("seed") not in (None, "")}) or [str(args.seed)]
        return report(rows, args.out, f"python experiments/uncertainty_coverage.py --seed {', '.join(seeds)}, "
                      f"the first {len(rows)} cases (from {args.from_csv.name})")  # fmt: skip
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, str(args.threads))
    import torch

    from dxq_lightning.training.checkpoints import export_release_checkpoint

    torch.set_num_threads(args.threads)
    real_available = (Path(args.data_root) / "SOURCES.md").is_file()
    cases = shard_cases(draw_cases(args, real_available), args.shard)
    previous = read_rows(args.out / "cases.csv") if (args.out / "cases.csv").is_file() else []
    rows = list(previous)  # an earlier run's rows are kept (and rewritten with the new ones)
    done = {case_key(r) for r in rows if r.get("seed", "") != ""}
    cases = [c for c in cases if case_key({"seed": args.seed, **c}) not in done]
    if len(cases) < args.cases and args.shard is None:
        print(f"{args.cases - len(cases)} of the {args.cases} cases are already in {args.out / 'cases.csv'}")
    with tempfile.TemporaryDirectory(prefix="uncertainty_coverage-") as tmp:
        work = Path(tmp)
        ckpt = work / f"model_{args.rounds}_rounds.ckpt"
        export_release_checkpoint(args.ckpt, ckpt, {"refinement_rounds": args.rounds})
        for case in cases:
            row = run_case(case, args, ckpt, work)
            rows.append(row)
            covered = sum(int(row.get(f"covered_{a}", 0)) for a in AXES)
            print(f"case {row['case']:3d} {row['data']:>12} {row['method']:>6} {row['frames']:2d} frame(s): "
                  f"{row['verdict']:9s} E_t {row.get('E_t', float('nan')):6.2f} cm, E_r {row.get('E_r', float('nan')):5.2f} deg, "
                  f"covered {covered}/6, {row['seconds']:.0f} s  {row['reasons']}", flush=True)  # fmt: skip
            write_csv(args.out / "cases.csv", rows)
    command = "python experiments/uncertainty_coverage.py " + (
        "--tiny" if args.tiny else f"--cases {args.cases} --seed {args.seed} --rounds {args.rounds} "
        f"--methods {' '.join(args.methods)} --real-share {args.real_share}"
        + (f" --network-input {args.network_input}" if args.network_input != "quarter" else "")
        + (" --per-frame-rigs" if args.per_frame_rigs else "")
    )  # fmt: skip
    return report(rows, args.out, command)


if __name__ == "__main__":
    main()
