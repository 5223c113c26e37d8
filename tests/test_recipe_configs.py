"""The CPU training recipe (checkpoints/README.md) as shipped, only made tiny: stage 1 trains the
encoders alone, stage 2 starts from its weights and trains everything, stage 3 adds residual-range
samples and two evaluation rounds; all log CSV curves."""

from __future__ import annotations

import csv
import json

import torch

from dxq_lightning.cli import main

TINY = "[64, 208]"


def _loggers(root):
    return json.dumps(
        [
            {"class_path": "lightning.pytorch.loggers.TensorBoardLogger", "init_args": {"save_dir": str(root)}},
            {"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": {"save_dir": str(root), "name": "csv"}},
        ]
    )


def _shrunk(stage_config, root, cache, steps):
    return [
        "fit",
        "--config", "configs/synthetic_cpu.yaml",
        "--config", stage_config,
        "--trainer.max_steps", str(steps),
        "--trainer.val_check_interval", "2",
        "--trainer.default_root_dir", str(root),
        "--trainer.logger", _loggers(root),
        "--trainer.enable_progress_bar", "false",
        "--trainer.log_every_n_steps", "1",
        "--model.iterations", "2",
        "--data.train.num_frames", "4",
        "--data.train.render_size", TINY,
        "--data.train.root", str(cache),
        "--data.val.num_frames", "2",
        "--data.val.render_size", TINY,
        "--data.test.num_frames", "2",
        "--data.test.render_size", TINY,
        "--data.image_size", TINY,
        "--data.batch_size", "2",
    ]  # fmt: skip


def test_recipe_stages_chain_through_init_from(tmp_path, capsys):
    stage1, stage2, cache = tmp_path / "stage1", tmp_path / "stage2", tmp_path / "cache"
    assert main(_shrunk("configs/recipe/stage1_encoders.yaml", stage1, cache, 2)) == 0
    first = torch.load(next(stage1.rglob("last.ckpt")), map_location="cpu", weights_only=True)
    assert first["hyper_parameters"]["feature_warmup_steps"] > 0
    rows = list(csv.DictReader(next(stage1.rglob("metrics.csv")).open()))
    assert any(r.get("val_match_u_err") for r in rows) and any(r.get("train_feature_loss") for r in rows)
    # stage 1 moved only the encoders: the GRU is still at its initialisation in stage 2's start
    assert any(k.startswith("net.update_block") for k in first["state_dict"])

    argv = _shrunk("configs/recipe/stage2_full.yaml", stage2, cache, 2)
    argv += ["--model.init_from", str(next(stage1.rglob("last.ckpt")))]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "| calibrated | Mean |" in out  # stage 2 ends with the test table
    second = torch.load(next(stage2.rglob("last.ckpt")), map_location="cpu", weights_only=True)
    hp = second["hyper_parameters"]
    assert hp["feature_warmup_steps"] == 0 and hp["feature_loss_weight"] > 0 and hp["depth_dilation"] == 3
    # the run started from stage 1's encoders: after 2 small steps they are still close to them
    key = "net.rgb_encoder.stem.0.weight"
    delta = (second["state_dict"][key] - first["state_dict"][key]).abs().max()
    fresh = torch.load(next(stage1.rglob("last.ckpt")), map_location="cpu", weights_only=True)["state_dict"][key]
    assert delta < 0.1 * fresh.abs().max()
    rows = list(csv.DictReader(next(stage2.rglob("metrics.csv")).open()))
    assert any(r.get("val_flow_u_corr") for r in rows) and any(r.get("train_flow_loss") for r in rows)

    # stage 3 continues from stage 2: residual-range samples in training, two rounds at evaluation
    stage3 = tmp_path / "stage3"
    argv = _shrunk("configs/recipe/stage3_residual.yaml", stage3, cache, 2)
    argv += ["--model.init_from", str(next(stage2.rglob("last.ckpt"))), "--data.max_rotation_deg", "[5, 5, 4]"]
    argv += ["--last_checkpoint.every_n_train_steps", "1"]  # the config saves every 128 steps
    assert main(argv) == 0
    third = torch.load(next(stage3.rglob("last.ckpt")), map_location="cpu", weights_only=True)
    assert third["hyper_parameters"]["refinement_rounds"] == 2
    import yaml

    data = yaml.safe_load(next(stage3.rglob("config.yaml")).read_text())["data"]
    assert data["residual_fraction"] == 0.5 and data["residual_max_rotation_deg"] == 1.0
    assert data["max_rotation_deg"] == [5.0, 5.0, 4.0]


def test_every_stage_renders_at_the_size_it_trains_and_evaluates(capsys):
    """Stages 1-3 run at 128 x 416, 5-7 at 192 x 624, stage 8 and the base config (the shipped model) at
    256 x 832, stage 10 (tried, not kept) at 320 x 1024, stage 11 (stacked on stage 8) at 256 x 832: in
    each, the training, validation and test scenes are rendered at the network's input size (a scene rendered at another size would be
    resized, and sparse depth must never be resampled), and validation runs the refinement rounds the
    stage ran with."""
    import pytest
    import yaml

    stage5 = "configs/recipe/stage5_resolution.yaml"
    # (input size, refinement rounds at evaluation): stages 1-2 ran with one round, 3-10 with two;
    # the base config evaluates the shipped model with four
    expected = {
        (): ([256, 832], 4),
        ("configs/recipe/stage1_encoders.yaml",): ([128, 416], 1),
        ("configs/recipe/stage2_full.yaml",): ([128, 416], 1),
        ("configs/recipe/stage3_residual.yaml",): ([128, 416], 2),
        (stage5,): ([192, 624], 2),
        (stage5, "configs/recipe/stage6_longer.yaml"): ([192, 624], 2),  # stacked on stage 5
        (stage5, "configs/recipe/stage7_more_scenes.yaml"): ([192, 624], 2),
        (stage5, "configs/recipe/stage8_resolution256.yaml"): ([256, 832], 2),
        (stage5, "configs/recipe/stage10_resolution320.yaml"): ([320, 1024], 2),
        (stage5, "configs/recipe/stage8_resolution256.yaml", "configs/recipe/stage11_pose_weight.yaml"): (
            [256, 832],
            2,
        ),
    }
    for stages, (size, rounds) in expected.items():
        argv = ["fit", "--config", "configs/synthetic_cpu.yaml"]
        for stage in stages:
            argv += ["--config", stage]
        with pytest.raises(SystemExit):
            main(argv + ["--print_config"])
        config = yaml.safe_load(capsys.readouterr().out)
        data = config["data"]
        sizes = [data["image_size"]] + [data[split]["render_size"] for split in ("train", "val", "test")]
        assert sizes == [size] * 4, (stages, sizes)
        assert config["model"]["refinement_rounds"] == rounds, stages


def test_the_random_rig_stages_see_every_image_whole_at_the_budget_they_render(capsys):
    """Stages 12 and 13 (randomized rigs): every image is seen at its own aspect (data.pixel_budget), the
    random-rig scenes are rendered at that budget, and the KITTI-like scenes at a size the budget maps to
    itself, so that no scene is resampled."""
    import pytest
    import yaml

    from dxq_lightning.data.sizing import network_image_size

    base = ["fit", "--config", "configs/synthetic_cpu.yaml"]
    for name in ("stage5_resolution", "stage8_resolution256", "stage11_pose_weight", "stage12_random_rigs"):
        base += ["--config", f"configs/recipe/{name}.yaml"]
    for extra in ([], ["--config", "configs/recipe/stage13_scene_types.yaml"]):
        with pytest.raises(SystemExit):
            main(base + extra + ["--print_config"])
        data = yaml.safe_load(capsys.readouterr().out)["data"]
        budget = data["pixel_budget"]
        blocks = data["train"] + [data["val"]]
        assert any(b["rig"] == "random" for b in blocks) and any(b["rig"] is None for b in blocks)
        for block in blocks:
            if block["rig"] == "random":
                assert block["pixel_budget"] == budget
            else:
                assert network_image_size(*block["render_size"], budget) == tuple(block["render_size"])
        if extra:
            assert {"highway", "parking", "offroad"} <= set(data["train"][0]["scene_types"])
