# The CPU training recipe of the shipped models, in order (docs/recipe.md). Run it, or resume it where
# it stopped, with
#
#   python -m dxq_lightning.training.recipe [--from N] [--dry-run]
#
# Each stage is one `dxq fit` of `base` with the stage's configs stacked on it (in this order), started
# from the previous stage's weights (`--model.init_from`), writing into runs/recipe/stage<N>_<name>
# (TensorBoard and CSV logs, checkpoints), then exported (`dxq export-checkpoint`, weights and settings
# only) to `weights` (default: runs/recipe/stage<N>_<name>/weights.ckpt). A stage whose weights exist is
# done; a stage with a last.ckpt continues from it.
base: configs/synthetic_cpu.yaml
run_root: runs/recipe
stages:
  - name: encoders
    configs: [configs/recipe/stage1_encoders.yaml]
  - name: full
    configs: [configs/recipe/stage2_full.yaml]
  - name: residual
    configs: [configs/recipe/stage3_residual.yaml]
  - name: resolution192
    configs: [configs/recipe/stage4_resolution192.yaml]
  - name: longer
    configs: [configs/recipe/stage4_resolution192.yaml, configs/recipe/stage5_longer.yaml]
  - name: more_scenes
    configs: [configs/recipe/stage4_resolution192.yaml, configs/recipe/stage6_more_scenes.yaml]
  - name: resolution256
    configs: [configs/recipe/stage4_resolution192.yaml, configs/recipe/stage7_resolution256.yaml]
  - name: pose_weight
    configs:
      - configs/recipe/stage4_resolution192.yaml
      - configs/recipe/stage7_resolution256.yaml
      - configs/recipe/stage8_pose_weight.yaml
    weights: checkpoints/dxq_small_synthetic.ckpt
    export_set: &inference
      - inference.inference_weighting=weighted
      - pose_layer.prior_strength=0.3
      - inference.refinement_rounds=4
  - name: random_rigs
    configs:
      - configs/recipe/stage4_resolution192.yaml
      - configs/recipe/stage7_resolution256.yaml
      - configs/recipe/stage8_pose_weight.yaml
      - configs/recipe/stage9_random_rigs.yaml
    export_set: *inference
  - name: scene_types
    configs:
      - configs/recipe/stage4_resolution192.yaml
      - configs/recipe/stage7_resolution256.yaml
      - configs/recipe/stage8_pose_weight.yaml
      - configs/recipe/stage9_random_rigs.yaml
      - configs/recipe/stage10_scene_types.yaml
    export_set: *inference
  - name: more_types
    configs:
      - configs/recipe/stage4_resolution192.yaml
      - configs/recipe/stage7_resolution256.yaml
      - configs/recipe/stage8_pose_weight.yaml
      - configs/recipe/stage9_random_rigs.yaml
      - configs/recipe/stage11_more_types.yaml
    export_set:  # the prior chosen for randomized rigs (docs/training_log.md)
      - inference.inference_weighting=weighted
      - pose_layer.prior_strength=1.0
      - inference.refinement_rounds=4
  - name: suburb
    configs:
      - configs/recipe/stage4_resolution192.yaml
      - configs/recipe/stage7_resolution256.yaml
      - configs/recipe/stage8_pose_weight.yaml
      - configs/recipe/stage9_random_rigs.yaml
      - configs/recipe/stage12_suburb.yaml
    export_set: &anyrig  # stage 11's, and a Huber kernel of 3 px in the pose layer (chosen on tuning rigs)
      - inference.inference_weighting=weighted
      - pose_layer.prior_strength=1.0
      - inference.refinement_rounds=4
      - pose_layer.huber_delta=3
  - name: bf16
    configs:
      - configs/recipe/stage4_resolution192.yaml
      - configs/recipe/stage7_resolution256.yaml
      - configs/recipe/stage8_pose_weight.yaml
      - configs/recipe/stage9_random_rigs.yaml
      - configs/recipe/stage13_bf16.yaml
    export_set: *anyrig
  - name: wider_gru
    configs:
      - configs/recipe/stage4_resolution192.yaml
      - configs/recipe/stage7_resolution256.yaml
      - configs/recipe/stage8_pose_weight.yaml
      - configs/recipe/stage9_random_rigs.yaml
      - configs/recipe/stage13_bf16.yaml
      - configs/recipe/stage14_wider_gru.yaml
    weights: checkpoints/dxq_small_anyrig.ckpt
    export_set: *anyrig
extras:  # run only when named (--stage NAME): not part of the chain
  - name: kitti360_finetune
    configs: [configs/recipe/kitti360_finetune.yaml]
    init_from: checkpoints/dxq_small_synthetic.ckpt
  - name: kitti360_finetune_anyrig
    configs: [configs/recipe/kitti360_finetune.yaml, configs/recipe/kitti360_finetune_anyrig.yaml]
    init_from: checkpoints/dxq_small_anyrig.ckpt
    export_set:
      - inference.inference_weighting=weighted
      - pose_layer.prior_strength=1.0
      - inference.refinement_rounds=4
