"""Run ``notebooks/explore_calibration.ipynb`` end to end, so that it never rots.

The notebook runs in a fresh Jupyter kernel of this very interpreter (the kernelspec is
written to a temporary folder, so a user-level ``python3`` kernel pointing at another Python
cannot take its place). Its parameters are overridden in a cell inserted after its
``parameters`` cell (Papermill's convention, without Papermill) to fit a 2-core CPU: a small
image, 2 GRU iterations, a few training steps. A cell appended at the end dumps the numbers
the notebook computed, and the test checks them against references computed here: numpy for
the initial calibration error, ``scipy.stats`` for the uncertainty fit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
ipykernel_kernelspec = pytest.importorskip("ipykernel.kernelspec")
scipy_stats = pytest.importorskip("scipy.stats")

from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import AsyncKernelManager

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "explore_calibration.ipynb"
KERNEL_NAME = "dxq-notebook-test"
CELL_TIMEOUT_S = 600  # generous: the CPU is shared with other jobs
SUMMARY_TAG = "NOTEBOOK_SUMMARY "

# What the notebook must define in its parameters cell (the test overrides some of them).
PARAMETERS = ("CHECKPOINT", "TRAIN_STEPS", "USE_REAL_DATA", "IMAGE_SIZE", "SEED", "FRAME_INDEX")

# Small enough for ~10 s of compute per run on 2 cores; (64, 192) is the smallest size the
# 4-level correlation pyramid accepts (64 = 8 * 2^3).
FAST = {"IMAGE_SIZE": (64, 192), "GRU_ITERATIONS": 2, "MAX_POINTS": 3000, "TRAIN_FRAMES": 2}

SUMMARY_CELL = f"""
import json
print({SUMMARY_TAG!r} + json.dumps({{
    "model_label": MODEL_LABEL,
    "use_real": bool(use_real),
    "frame_id": sample["frame_id"],
    "gru_iterations": int(calibrator.net.iterations),
    "net_sum": float(sum(v.double().sum() for v in calibrator.net.state_dict().values() if v.is_floating_point())),
    "default_settings": calibrator.settings == type(calibrator.settings)(),
    "errors": errors,
    "fit": fit,
    "u": u.tolist(),
    "e": e.tolist(),
    "T_init": T_init[0].tolist(),
    "T_gt": T_gt[0].tolist(),
}}))
"""


def _read_notebook():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    return nb


def _parameters_index(nb) -> int:
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code" and "parameters" in cell.metadata.get("tags", []):
            return i
    raise AssertionError(f"{NOTEBOOK.name} has no code cell tagged 'parameters'")


def _kernel_manager(tmp_path: Path) -> AsyncKernelManager:
    """A kernel manager whose only kernel runs ``sys.executable -m ipykernel_launcher``."""
    kernels = tmp_path / "kernels"
    ipykernel_kernelspec.write_kernel_spec(kernels / KERNEL_NAME)
    specs = KernelSpecManager(kernel_dirs=[str(kernels)], ensure_native_kernel=False)
    return AsyncKernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=specs)


def _execute(tmp_path: Path, overrides: dict) -> tuple[object, dict, str]:
    """Run the notebook with ``overrides``; return the executed notebook, its summary and its text output."""
    nb = _read_notebook()
    injected = "\n".join(f"{name} = {value!r}" for name, value in overrides.items())
    nb.cells.insert(
        _parameters_index(nb) + 1,
        nbformat.v4.new_code_cell(injected, metadata={"tags": ["injected-parameters"]}),
    )
    nb.cells.append(nbformat.v4.new_code_cell(SUMMARY_CELL))
    client = nbclient.NotebookClient(
        nb,
        km=_kernel_manager(tmp_path),
        timeout=CELL_TIMEOUT_S,
        resources={"metadata": {"path": str(NOTEBOOK.parent)}},  # run from notebooks/, as a user would
    )
    client.execute()  # raises CellExecutionError, with the traceback, if any cell fails

    stdout = "".join(
        output.get("text", "")
        for cell in nb.cells
        if cell.cell_type == "code"
        for output in cell.outputs
        if output.output_type == "stream" and output.get("name") == "stdout"
    )
    lines = [line for line in stdout.splitlines() if line.startswith(SUMMARY_TAG)]
    assert len(lines) == 1, "the summary cell printed nothing"
    return nb, json.loads(lines[0][len(SUMMARY_TAG) :]), stdout


def _figures(nb) -> int:
    return sum(
        1
        for cell in nb.cells
        if cell.cell_type == "code"
        for output in cell.outputs
        if output.output_type == "display_data" and "image/png" in output.get("data", {})
    )


def _check_results(summary: dict, stdout: str) -> None:
    errors = summary["errors"]
    assert set(errors) == {
        "initial (T_init)",
        "weighted Gauss-Newton",
        "gated Gauss-Newton",
        "oracle (ground-truth flow)",
        "DXQCalibrator (the model's settings)",
    }

    # Initial error against numpy: dT = inv(T_init) T_gt, rotation angle from the trace.
    dT = np.linalg.inv(np.array(summary["T_init"])) @ np.array(summary["T_gt"])
    angle_deg = math.degrees(math.acos(np.clip((np.trace(dT[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
    initial = errors["initial (T_init)"]
    assert initial["geodesic_deg"] == pytest.approx(angle_deg, rel=1e-6, abs=1e-9)
    assert initial["E_t"] == pytest.approx(100.0 * np.linalg.norm(dT[:3, 3]), rel=1e-6)
    assert angle_deg > 0.1, "the test perturbation is too small to tell the oracle from T_init"

    # The oracle (ground-truth flow) recovers the perturbation to numerical precision.
    oracle = errors["oracle (ground-truth flow)"]
    assert oracle["geodesic_deg"] < 1e-3 and oracle["E_r"] < 1e-3
    assert oracle["E_t"] < 1e-3  # cm
    assert oracle["geodesic_deg"] < 1e-3 * initial["geodesic_deg"]
    for name in ("weighted Gauss-Newton", "gated Gauss-Newton", "DXQCalibrator (the model's settings)"):
        assert all(math.isfinite(v) for v in errors[name].values()), name
    if summary["default_settings"]:  # the paper's gate, one round: the calibrator is the gated solve
        for key, value in errors["gated Gauss-Newton"].items():
            assert errors["DXQCalibrator (the model's settings)"][key] == pytest.approx(value, rel=1e-6, abs=1e-9)

    # The uncertainty fit against scipy on the same per-point pairs.
    u, e, fit = np.array(summary["u"]), np.array(summary["e"]), summary["fit"]
    assert len(u) == len(e) == fit["n"] > 100
    reference = scipy_stats.linregress(u, e)
    assert fit["slope"] == pytest.approx(reference.slope, rel=1e-6, abs=1e-9)
    assert fit["intercept"] == pytest.approx(reference.intercept, rel=1e-6, abs=1e-9)
    assert fit["r2"] == pytest.approx(reference.rvalue**2, rel=1e-6, abs=1e-9)
    assert fit["spearman"] == pytest.approx(scipy_stats.spearmanr(u, e).statistic, rel=1e-6, abs=1e-9)

    # What a user reads: the error table with the oracle row and the model label.
    assert "oracle (ground-truth flow)" in stdout
    assert summary["model_label"] in stdout


def test_notebook_is_saved_without_outputs():
    nb = _read_notebook()
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, (
                f"{NOTEBOOK.name} is saved with outputs; clear them before committing"
            )
    source = nb.cells[_parameters_index(nb)].source
    assert _parameters_index(nb) == next(i for i, c in enumerate(nb.cells) if c.cell_type == "code")
    for name in PARAMETERS:
        assert f"\n{name} = " in f"\n{source}", f"parameters cell does not set {name}"
    assert NOTEBOOK.stat().st_size < 100_000


def test_notebook_runs_on_synthetic_data_with_a_briefly_trained_model(tmp_path):
    nb, summary, stdout = _execute(tmp_path, {**FAST, "USE_REAL_DATA": False, "TRAIN_STEPS": 3})
    assert summary["use_real"] is False
    assert summary["frame_id"].startswith("synthetic/")
    assert "briefly trained" in summary["model_label"] and "not representative" in summary["model_label"]
    # inputs, training curve, flow maps, uncertainty maps, projection panel, fit scatter
    assert _figures(nb) >= 6
    _check_results(summary, stdout)


@pytest.mark.real_data
def test_notebook_runs_on_a_real_frame_with_a_dxq_fit_checkpoint(
    tmp_path, data_root, tiny_trained_run, monkeypatch
):
    torch = pytest.importorskip("torch")
    _, checkpoint = tiny_trained_run  # a real `dxq fit` checkpoint (LightningCLI hyperparameters included)
    saved = torch.load(checkpoint, map_location="cpu", weights_only=False)
    net_sum = sum(
        float(v.double().sum())
        for k, v in saved["state_dict"].items()
        if k.startswith("net.") and v.is_floating_point()
    )

    monkeypatch.setenv("DXQ_DATA_ROOT", str(data_root))  # the kernel inherits it
    # GRU_ITERATIONS=1 and TRAIN_STEPS>0 must both be ignored: the checkpoint brings its own model.
    overrides = {
        **FAST,
        "GRU_ITERATIONS": 1,
        "USE_REAL_DATA": "auto",
        "CHECKPOINT": str(checkpoint),
        "TRAIN_STEPS": 5,
    }
    nb, summary, stdout = _execute(tmp_path, overrides)
    assert summary["use_real"] is True
    assert summary["frame_id"].startswith("2011_09_26_drive_unknown_sync/")
    assert summary["gru_iterations"] == saved["hyper_parameters"]["network"]["iterations"] != 1
    assert summary["net_sum"] == pytest.approx(net_sum, rel=1e-9)  # the checkpoint's weights, untouched
    assert checkpoint.name in summary["model_label"]
    assert _figures(nb) == 5  # no training curve: nothing was trained
    _check_results(summary, stdout)
