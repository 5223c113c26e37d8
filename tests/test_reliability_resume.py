"""A checkpoint restores only what a resume or an inference needs; anything else is one line.

A checkpoint that loads with ``weights_only=True`` can still carry callback paths (a resumed
``ModelCheckpoint`` deletes its "previous" files), generator states, hyper-parameters and
sizes. Each crafted entry below is refused naming the file and the key, and the deletion guard
is checked on its own: it removes only a ``.ckpt`` file inside its own (resolved) folder.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dxq_lightning.cli.calibrate import calibrate_main
from dxq_lightning.cli import main
from dxq_lightning.data.errors import DataError
from dxq_lightning.model.checkpoint import read_checkpoint
from dxq_lightning.model.checkpoint_content import CHECKPOINT_KEYS
from dxq_lightning.training.confined import CheckedCheckpointIO, ModelCheckpoint


def _load(ckpt: Path) -> dict:
    return torch.load(ckpt, map_location="cpu", weights_only=True)


def _save(checkpoint: dict, path: Path) -> Path:
    torch.save(checkpoint, path)
    return path


def _model_checkpoint_key(checkpoint: dict) -> str:
    return next(k for k in checkpoint["callbacks"] if k.startswith("ModelCheckpoint"))


@pytest.fixture()
def victim(tmp_path):
    """A folder outside every run, with a file in it, that no checkpoint may make disappear."""
    folder = tmp_path / "victim"
    folder.mkdir()
    (folder / "precious.txt").write_text("keep me")
    return folder


@pytest.mark.parametrize(
    "entry", ["best_k_models", "best_model_path", "kth_best_model_path", "last_model_path"]
)
def test_a_callback_path_leaving_its_folder_is_refused(tiny_trained_run, tmp_path, victim, capsys, entry):
    """``dir/../../victim``: Lightning's own guard compares unresolved paths and would delete it."""
    cfg, ckpt = tiny_trained_run
    checkpoint = _load(ckpt)
    key = _model_checkpoint_key(checkpoint)
    state = checkpoint["callbacks"][key]
    escape = os.path.join(state["dirpath"], *[".."] * len(Path(state["dirpath"]).parts), *victim.parts[1:])
    assert Path(os.path.realpath(escape)) == victim.resolve()
    if entry == "best_k_models":
        state["best_k_models"] = {escape: torch.tensor(0.0)}
    else:
        state[entry] = escape
    crafted = _save(checkpoint, tmp_path / "crafted.ckpt")
    root = tmp_path / "run"
    code = main(
        ["fit", "--config", str(cfg), "--trainer.default_root_dir", str(root), "--ckpt_path", str(crafted)]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and str(crafted) in err[-1] and f"callbacks.{key}.{entry}" in err[-1]
    assert (victim / "precious.txt").read_text() == "keep me" and not root.exists()


def test_a_symbolic_link_out_of_the_folder_is_refused(tiny_trained_run, tmp_path, victim):
    _, ckpt = tiny_trained_run
    checkpoint = _load(ckpt)
    key = _model_checkpoint_key(checkpoint)
    folder = tmp_path / "ckpts"
    folder.mkdir()
    (folder / "link").symlink_to(victim)
    checkpoint["callbacks"][key].update(dirpath=str(folder), best_model_path=str(folder / "link" / "x.ckpt"))
    with pytest.raises(DataError, match=r"crafted\.ckpt: refused: .*best_model_path"):
        read_checkpoint(_save(checkpoint, tmp_path / "crafted.ckpt"))


@pytest.mark.parametrize(
    ("change", "key"),
    [
        (lambda c: c.update(evil={"cmd": "rm -rf /"}), "'evil'"),
        (lambda c: c["callbacks"].update({"Injected{}": {"path": "/etc"}}), "callbacks.Injected{}"),
        (lambda c: c["hyper_parameters"].update(_instantiator="os.system"), "hyper_parameters._instantiator"),
        (
            lambda c: c["dxq_rng_states"].update(numpy=("MT19937", torch.zeros(3), 0, 0, 0.0)),
            "dxq_rng_states",
        ),
        (lambda c: c["hyper_parameters"]["network"].update(iterations=10**9), "hyper_parameters.network.iterations"),
        (lambda c: c["hyper_parameters"]["optim"].update(lr=math.nan), "hyper_parameters.optim.lr"),
        (lambda c: c["hyper_parameters"].update(gn_iterations=10**9), "hyper_parameters.pose_layer.iterations"),
        (lambda c: c["hyper_parameters"]["inference"].update(refinement_iterations=10**9),
         "hyper_parameters.inference.refinement_iterations"),
        (lambda c: c.update(global_step=-5), "global_step"),
        (lambda c: c.update(datamodule_hyper_parameters={"image_size": [10**6, 10**6]}), "image_size"),
        (lambda c: c.update(datamodule_hyper_parameters={"pixel_budget": 10**15}), "pixel_budget"),
    ],
)
def test_content_beyond_a_resume_is_refused_naming_the_key(tiny_trained_run, tmp_path, change, key):
    _, ckpt = tiny_trained_run
    checkpoint = _load(ckpt)
    change(checkpoint)
    crafted = _save(checkpoint, tmp_path / "crafted.ckpt")
    with pytest.raises(DataError) as info:
        read_checkpoint(crafted)
    assert str(info.value).startswith(f"{crafted}: refused") and key in str(info.value)
    with pytest.raises(DataError):  # the reader Lightning uses for --ckpt_path refuses the same file
        CheckedCheckpointIO().load_checkpoint(crafted)


def test_nan_weights_are_blamed_on_the_checkpoint(tiny_trained_run, tmp_path, capsys):
    _, ckpt = tiny_trained_run
    checkpoint = _load(ckpt)
    name = next(
        k for k, v in checkpoint["state_dict"].items() if k.startswith("net.") and v.is_floating_point()
    )
    checkpoint["state_dict"][name] = checkpoint["state_dict"][name].clone().fill_(math.nan)
    crafted = _save(checkpoint, tmp_path / "nan.ckpt")
    code = calibrate_main(
        ["--ckpt", str(crafted), "--data", str(tmp_path / "rig"), "--out", str(tmp_path / "out")]
    )
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and str(crafted) in line and f"state_dict.{name}" in line and "NaN" in line


def test_a_stored_size_is_refused_before_any_memory_is_taken(tiny_trained_run, tmp_path):
    """``size_config`` claiming a network of 10^12 weights: named at once, not a MemoryError later."""
    _, ckpt = tiny_trained_run
    checkpoint = _load(ckpt)
    checkpoint["hyper_parameters"]["network"]["size_config"] = {"hidden_dim": 10**6}
    crafted = _save(checkpoint, tmp_path / "huge.ckpt")
    start = time.perf_counter()
    with pytest.raises(
        DataError, match=r"huge\.ckpt: its hyper-parameters .*hidden_dim.* do not fit its weights"
    ):
        read_checkpoint(crafted)
    assert time.perf_counter() - start < 20


@pytest.mark.parametrize(
    ("name", "value", "expected"),
    [("trainer", "x", ["'trainer'"]), ("pose_solver", "os.system", ["pose_solver", "gauss_newton"])],
)
def test_an_injected_or_bad_hyper_parameter_names_the_checkpoint(
    tiny_trained_run, tmp_path, capsys, name, value, expected
):
    cfg, ckpt = tiny_trained_run
    checkpoint = _load(ckpt)
    checkpoint["hyper_parameters"][name] = value
    crafted = _save(checkpoint, tmp_path / "injected.ckpt")
    code = main(
        [
            "test",
            "--config",
            str(cfg),
            "--ckpt_path",
            str(crafted),
            "--trainer.default_root_dir",
            str(tmp_path / "r"),
        ]
    )
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and str(crafted) in line and all(word in line for word in expected)


def test_a_folder_given_as_checkpoint_is_called_a_folder(tmp_path, capsys):
    folder = tmp_path / "model.ckpt"
    folder.mkdir()
    code = calibrate_main(
        ["--ckpt", str(folder), "--data", str(tmp_path / "rig"), "--out", str(tmp_path / "out")]
    )
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and str(folder) in line and "is a directory" in line


def test_the_real_checkpoints_pass(tiny_trained_run):
    _, ckpt = tiny_trained_run
    assert read_checkpoint(ckpt)["state_dict"]
    assert CheckedCheckpointIO().load_checkpoint(ckpt)["callbacks"]


def _trainer_removing_files() -> SimpleNamespace:
    return SimpleNamespace(strategy=SimpleNamespace(remove_checkpoint=lambda p: os.remove(p)))


def test_a_checkpoint_callback_deletes_only_its_own_files(tmp_path, victim):
    folder = tmp_path / "ckpts"
    folder.mkdir()
    callback = ModelCheckpoint(dirpath=str(folder))
    (victim / "old.ckpt").write_text("x")
    (folder / "link.ckpt").symlink_to(victim / "old.ckpt")
    (folder / "sub.ckpt").mkdir()
    trainer = _trainer_removing_files()
    for outside in (
        str(folder / ".." / "victim" / "old.ckpt"),  # '..' out of the folder
        str(folder / "link.ckpt"),  # a link to a file outside
        str(folder / "sub.ckpt"),  # a folder, which Lightning would remove recursively
        str(victim / "precious.txt"),
    ):
        callback._remove_checkpoint(trainer, outside)
    assert (
        (victim / "old.ckpt").exists()
        and (victim / "precious.txt").exists()
        and (folder / "sub.ckpt").is_dir()
    )
    (folder / "epoch1.ckpt").write_text("x")
    callback._remove_checkpoint(trainer, str(folder / "epoch1.ckpt"))
    assert not (folder / "epoch1.ckpt").exists()


# -- random checkpoints --------------------------------------------------------------------------
PLAIN = st.recursive(
    st.one_of(st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=8), st.booleans(), st.none(),
              st.builds(torch.zeros, st.integers(0, 3))),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)  # fmt: skip
KEYS = st.sampled_from(["callbacks", "loops", "hyper_parameters", "dxq_rng_states", "epoch", "global_step",
                        "optimizer_states", "datamodule_hyper_parameters", "hparams_name", "other"])  # fmt: skip


@settings(
    max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.dictionaries(KEYS, PLAIN, max_size=4), st.dictionaries(st.text(max_size=6), PLAIN, max_size=3))
# examples the fuzzing found once: a tensor where a mapping goes (its truth value is an error)
@example(entries={"dxq_rng_states": torch.zeros(0)}, hparams={})
@example(entries={"hyper_parameters": torch.zeros(0)}, hparams={})
@example(entries={"datamodule_hyper_parameters": torch.zeros(2)}, hparams={})
def test_fuzzed_checkpoints_are_read_or_refused_with_one_error(tmp_path_factory, entries, hparams):
    """Whatever a weights-only checkpoint holds, reading it gives a checkpoint or a ValueError naming it."""
    checkpoint = {"state_dict": {"net.w": torch.ones(2)}, **entries}
    if hparams:
        checkpoint["hyper_parameters"] = {"size": "small", **hparams}
    path = tmp_path_factory.mktemp("fuzz") / "fuzz.ckpt"
    torch.save(checkpoint, path)
    try:
        read_checkpoint(path)
    except ValueError as err:
        assert str(err).startswith(str(path)) and "\n" not in str(err)
    else:  # accepted: only entries a resume restores, with no hyper-parameters that build a network
        assert set(checkpoint) <= CHECKPOINT_KEYS and not hparams
