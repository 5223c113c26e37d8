"""The CPU training recipe (configs/recipe/recipe.yaml) as shipped, only made tiny: stage 1 trains the
encoders alone, stage 2 starts from its weights and trains everything, stage 3 adds residual-range
samples and two evaluation rounds; all log CSV curves. The runner's commands (--dry-run), and every
stage's stacked configs at the sizes it trains at."""

from __future__ import annotations

import csv
import json
import shlex
from pathlib import Path

import torch

from dxq_lightning.cli import main
from dxq_lightning.training.recipe import Stage, load_recipe
from dxq_lightning.training.recipe import main as recipe_main

TINY = "[64, 208]"


def _option(argv, name):
    return argv[argv.index(name) + 1]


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
        "--model.network.iterations", "2",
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
    assert first["hyper_parameters"]["optim"]["feature_warmup_steps"] > 0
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
    assert hp["optim"]["feature_warmup_steps"] == 0 and hp["loss"]["feature_weight"] > 0
    assert hp["network"]["depth_dilation"] == 3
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
    assert third["hyper_parameters"]["inference"]["refinement_rounds"] == 2
    import yaml

    data = yaml.safe_load(next(stage3.rglob("config.yaml")).read_text())["data"]
    assert data["residual_fraction"] == 0.5 and data["residual_max_rotation_deg"] == 1.0
    assert data["max_rotation_deg"] == [5.0, 5.0, 4.0]


def _stage_config(capsys, stage, recipe):
    import pytest
    import yaml

    argv = ["fit", "--config", recipe.base]
    for config in stage.configs:
        argv += ["--config", config]
    with pytest.raises(SystemExit):
        main(argv + ["--print_config"])
    return yaml.safe_load(capsys.readouterr().out)


def test_every_stage_renders_at_the_size_it_trains_and_evaluates(capsys):
    """Stages 1-3 run at 128 x 416, 4-6 at 192 x 624, 7 and the base config (the shipped model) at
    256 x 832, 8 (stacked on 7) at 256 x 832: in each, the training, validation and test scenes are
    rendered at the network's input size (a scene rendered at another size would be resized, and
    sparse depth must never be resampled), and validation runs the refinement rounds the stage ran with."""
    recipe = load_recipe()
    # (input size, refinement rounds at evaluation): stages 1-2 ran with one round, 3-8 with two;
    # the base config evaluates the shipped model with four
    expected = [([128, 416], 1)] * 2 + [([128, 416], 2)] + [([192, 624], 2)] * 3 + [([256, 832], 2)] * 2
    assert [s.name for s in recipe.stages[:8]][-1] == "pose_weight"
    base = _stage_config(capsys, Stage(0, "base", (), Path("."), Path(".")), recipe)
    cases = [(Stage(0, "base", (), Path("."), Path(".")), ([256, 832], 4))] + list(zip(recipe.stages, expected))
    for stage, (size, rounds) in cases:
        config = base if not stage.configs else _stage_config(capsys, stage, recipe)
        data = config["data"]
        sizes = [data["image_size"]] + [data[split]["render_size"] for split in ("train", "val", "test")]
        assert sizes == [size] * 4, (stage.name, sizes)
        assert config["model"]["inference"]["refinement_rounds"] == rounds, stage.name


def test_the_random_rig_stages_see_every_image_whole_at_the_budget_they_render(capsys):
    """Stages 9 to 12 (randomized rigs): every image is seen at its own aspect (data.pixel_budget), the
    random-rig scenes are rendered at that budget, and the KITTI-like scenes at a size the budget maps to
    itself, so that no scene is resampled."""
    from dxq_lightning.data.sizing import network_image_size

    recipe = load_recipe()
    for stage in recipe.stages[8:]:
        data = _stage_config(capsys, stage, recipe)["data"]
        budget = data["pixel_budget"]
        blocks = data["train"] + [data["val"]]
        assert any(b["rig"] == "random" for b in blocks) and any(b["rig"] is None for b in blocks)
        for block in blocks:
            if block["rig"] == "random":
                assert block["pixel_budget"] == budget
            else:
                assert network_image_size(*block["render_size"], budget) == tuple(block["render_size"])
        if stage.name in ("scene_types", "more_types"):
            assert {"highway", "parking", "offroad"} <= set(data["train"][0]["scene_types"])
        if stage.name == "suburb":
            assert data["train"][0]["scene_types"] == ["suburb"] and "offroad" in data["train"][1]["scene_types"]


def test_the_recipe_is_contiguous_and_each_stage_starts_from_the_one_before():
    recipe = load_recipe()
    assert [s.number for s in recipe.stages] == list(range(1, len(recipe.stages) + 1))
    assert recipe.stages[0].init_from is None
    for before, stage in zip(recipe.stages, recipe.stages[1:]):
        assert stage.init_from == before.weights
        assert stage.run_dir == Path("runs/recipe") / f"stage{stage.number}_{stage.name}"
        assert all(Path(c).is_file() for c in stage.configs)
    shipped = {s.name: s.weights for s in recipe.stages if s.weights.parent == Path("checkpoints")}
    assert shipped == {
        "pose_weight": Path("checkpoints/dxq_small_synthetic.ckpt"),
        "wider_gru": Path("checkpoints/dxq_small_anyrig.ckpt"),
    }
    # no stage config carries its own run folder or loggers: the runner derives them
    for config in Path("configs/recipe").glob("stage*.yaml"):
        text = config.read_text()
        assert "logger" not in text and "default_root_dir" not in text, config


def _write_recipe(tmp_path):
    import yaml

    recipe = {
        "base": "configs/synthetic_cpu.yaml",
        "run_root": str(tmp_path / "runs"),
        "stages": [
            {"name": "a", "configs": ["configs/recipe/stage1_encoders.yaml"]},
            {"name": "b", "configs": ["configs/recipe/stage2_full.yaml"]},
            {"name": "c", "configs": ["configs/recipe/stage3_residual.yaml"], "export_set": ["inference.refinement_rounds=4"],
             "weights_dtype": "float16"},
        ],
    }
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump(recipe))
    return path


def test_the_runner_prints_the_commands_it_would_run_and_resumes(tmp_path, capsys):
    path = _write_recipe(tmp_path)
    runs = tmp_path / "runs"
    assert recipe_main(["--recipe", str(path), "--dry-run"]) == 0
    lines = [shlex.split(line) for line in capsys.readouterr().out.splitlines() if not line.startswith("#")]
    fits = [line for line in lines if line[1] == "fit"]
    exports = [line for line in lines if line[1] == "export-checkpoint"]
    assert len(fits) == len(exports) == 3
    assert fits[0][:6] == ["dxq", "fit", "--config", "configs/synthetic_cpu.yaml", "--config", "configs/recipe/stage1_encoders.yaml"]
    assert "--model.init_from" not in fits[0]
    assert _option(fits[0], "--trainer.default_root_dir") == str(runs / "stage1_a")
    loggers = json.loads(_option(fits[0], "--trainer.logger"))
    assert [lg["init_args"]["save_dir"] for lg in loggers] == [str(runs / "stage1_a")] * 2
    assert _option(fits[1], "--model.init_from") == str(runs / "stage1_a" / "weights.ckpt")
    assert exports[2][-5:] == [str(runs / "stage3_c" / "weights.ckpt"), "--set", "inference.refinement_rounds=4",
                               "--weights-dtype", "float16"]
    assert "--weights-dtype" not in exports[1]  # float32 unless a stage asks

    # stage 1 done (its weights exist), stage 2 interrupted (a last.ckpt): skip 1, continue 2 from it
    (runs / "stage1_a").mkdir(parents=True)
    (runs / "stage1_a" / "weights.ckpt").write_bytes(b"")
    last = runs / "stage2_b" / "lightning_logs" / "version_0" / "checkpoints" / "last.ckpt"
    last.parent.mkdir(parents=True)
    last.write_bytes(b"")
    assert recipe_main(["--recipe", str(path), "--dry-run", "--", "--trainer.max_steps", "2"]) == 0
    out = capsys.readouterr().out
    assert "# stage 1 (a): done" in out
    lines = [shlex.split(line) for line in out.splitlines() if not line.startswith("#")]
    fits = [line for line in lines if line[1] == "fit"]
    assert len(fits) == 2 and _option(fits[0], "--ckpt_path") == str(last) and "--model.init_from" not in fits[0]
    assert fits[0][-2:] == ["--trainer.max_steps", "2"]
    assert [line[2] for line in lines if line[1] == "export-checkpoint"][0] == str(last)

    assert recipe_main(["--recipe", str(path), "--dry-run", "--from", "3"]) == 0
    out = capsys.readouterr().out
    fits = [line for line in out.splitlines() if line.startswith("dxq fit")]
    assert "# stage 2 (b): skipped" in out and len(fits) == 1 and "stage3_residual" in fits[0]
    # a later stage's weights exist: the recipe goes on after it
    (runs / "stage1_a" / "weights.ckpt").unlink()
    (runs / "stage2_b" / "weights.ckpt").write_bytes(b"")
    assert recipe_main(["--recipe", str(path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    fits = [line for line in out.splitlines() if line.startswith("dxq fit")]
    assert "# stage 1 (a): skipped" in out and len(fits) == 1 and "stage3_residual" in fits[0]
    assert recipe_main(["--recipe", "configs/recipe/recipe.yaml", "--dry-run"]) == 0
    out = capsys.readouterr().out  # the shipped files are stage 8's and 14's weights: nothing left to run
    assert "# stage 14 (wider_gru): done" in out and not [line for line in out.splitlines() if line.startswith("dxq ")]
    assert recipe_main(["--recipe", str(path), "--stage", "nope"]) == 2
    assert "no stage named 'nope'" in capsys.readouterr().err


STACKS = [
    ["configs/synthetic_cpu.yaml"],
    ["configs/kitti_odometry.yaml"],
    *[["configs/kitti_odometry.yaml", f"configs/{name}.yaml"] for name in (
        "kitti_odometry_base", "kitti_odometry_diff", "kitti360_finetune", "exp1_right_camera", "exp2_kitti_object",
        "exp3_kitti360",
    )],
    ["configs/synthetic_cpu.yaml", "configs/recipe/kitti360_finetune.yaml"],
    ["configs/synthetic_cpu.yaml", "configs/recipe/kitti360_finetune.yaml",
     "configs/recipe/kitti360_finetune_anyrig.yaml"],
    ["configs/synthetic_cpu.yaml", *[f"configs/recipe/{name}.yaml" for name in (
        "stage4_resolution192", "stage7_resolution256", "stage8_pose_weight", "stage9_random_rigs",
    )], "configs/tried/real_frames.yaml", "configs/tried/real_frames_remount.yaml"],
    ["configs/synthetic_cpu.yaml", *[f"configs/recipe/{name}.yaml" for name in (
        "stage4_resolution192", "stage7_resolution256", "stage8_pose_weight", "stage9_random_rigs",
    )], "configs/tried/suburb.yaml"],
    ["configs/synthetic_cpu.yaml", "configs/recipe/stage4_resolution192.yaml", "configs/tried/resolution320.yaml"],
    ["configs/synthetic_cpu.yaml", "configs/random_rigs_test.yaml"],
    ["configs/synthetic_cpu.yaml", *[f"configs/recipe/{name}.yaml" for name in (
        "stage4_resolution192", "stage7_resolution256", "stage8_pose_weight", "stage9_random_rigs", "stage13_bf16",
    )], "configs/tried/global_motion.yaml"],
    ["configs/synthetic_cpu.yaml", *[f"configs/recipe/{name}.yaml" for name in (
        "stage4_resolution192", "stage7_resolution256", "stage8_pose_weight", "stage9_random_rigs", "stage13_bf16",
    )], "configs/tried/pose_weight160.yaml"],
    ["configs/synthetic_cpu.yaml", *[f"configs/recipe/{name}.yaml" for name in (
        "stage4_resolution192", "stage7_resolution256", "stage8_pose_weight", "stage9_random_rigs", "stage13_bf16",
        "stage14_wider_gru",
    )], "configs/tried/longer_wider.yaml"],
    ["configs/synthetic_cpu.yaml", *[f"configs/recipe/{name}.yaml" for name in (
        "stage4_resolution192", "stage7_resolution256", "stage8_pose_weight", "stage9_random_rigs", "stage13_bf16",
        "stage14_wider_gru",
    )], "configs/tried/wider_encoders.yaml"],
    ["configs/synthetic_cpu.yaml", *[f"configs/recipe/{name}.yaml" for name in (
        "stage4_resolution192", "stage7_resolution256", "stage8_pose_weight", "stage9_random_rigs", "stage13_bf16",
        "stage14_wider_gru",
    )], "configs/tried/lidar_intensity.yaml"],
    ["configs/synthetic_cpu.yaml", *[f"configs/recipe/{name}.yaml" for name in (
        "stage4_resolution192", "stage7_resolution256", "stage8_pose_weight", "stage9_random_rigs", "stage13_bf16",
        "stage14_wider_gru",
    )], "configs/tried/translation_residuals.yaml"],
]  # fmt: skip


def test_every_config_parses_into_the_nested_model_settings(capsys):
    """Every YAML under configs/ (stacked as its header says) parses, and its model keys are the groups'."""
    import pytest
    import yaml

    listed = {config for stack in STACKS for config in stack}
    recipe = load_recipe()
    listed |= {config for stage in (*recipe.stages, *recipe.extras) for config in stage.configs}
    assert listed == {str(p) for p in Path("configs").rglob("*.yaml") if p.name != "recipe.yaml"}
    groups = {"network", "pose_layer", "inference", "loss", "optim", "panel_every_n_steps", "init_from"}
    for stack in STACKS:
        argv = ["fit"] + [arg for config in stack for arg in ("--config", config)] + ["--print_config"]
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == 0, stack
        assert set(yaml.safe_load(capsys.readouterr().out)["model"]) == groups, stack


def test_a_malformed_stage_is_refused_with_the_file_and_the_stage(tmp_path):
    import pytest
    import yaml

    def recipe_with(stage):
        path = tmp_path / "recipe.yaml"
        path.write_text(yaml.safe_dump({"base": "configs/synthetic_cpu.yaml", "stages": [stage]}))
        return path

    with pytest.raises(ValueError, match=r"recipe\.yaml: every stage needs a name and a list of configs"):
        load_recipe(recipe_with({"name": "a"}))
    with pytest.raises(ValueError, match=r"recipe\.yaml: stage 'a' has unknown keys \['weight'\]"):
        load_recipe(recipe_with({"name": "a", "configs": ["x.yaml"], "weight": "w.ckpt"}))
    with pytest.raises(ValueError, match=r"stage 'a': weights_dtype 'int8' is not float32 or float16"):
        load_recipe(recipe_with({"name": "a", "configs": ["x.yaml"], "weights_dtype": "int8"}))
