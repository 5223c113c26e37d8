# A trial beyond stage 13: stage 13 continued 768 steps on its own scenes with the pose loss weighted
# 4x more (loss.geodesic_weight 160 instead of 40), in bfloat16, from stage 13's weights
# (checkpoints/dxq_small_anyrig.ckpt), stacked like stage 13:
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/recipe/stage7_resolution256.yaml --config configs/recipe/stage8_pose_weight.yaml \
#       --config configs/recipe/stage9_random_rigs.yaml --config configs/recipe/stage13_bf16.yaml \
#       --config configs/tried/pose_weight160.yaml --model.init_from checkpoints/dxq_small_anyrig.ckpt \
#       --trainer.default_root_dir runs/tried/pose_weight160
#
# Result (docs/experiments.md, "Which part of the rig"): a wash on the tuning rigs at the shipped inference
# settings (seed 9300: E_t 8.25 against stage 13's 8.01 cm; seed 1300: 7.02 against 7.42), so not shipped.
#
# Why: on randomized rigs the last round's flow errors are shared by the points of a frame, a motion
# (experiments/late_round_flow.py: shuffled among the points they would give 1.0 cm instead of 8.5).
# The flow loss is a per-pixel L1: it charges a shared error pattern the same as scattered errors of the
# same size. The pose loss charges only what the pose layer turns into a pose error, the shared part,
# so a larger share of it is aimed at the failure that the diagnosis found. On the KITTI-like rig the
# pose weight was the lever that moved the translation (stage 8 -> 11 of the first recipe: 10 -> 40).
trainer:
  max_steps: 768
  precision: bf16-mixed
model:
  loss:
    geodesic_weight: 160.0
  optim:
    lr: 1.0e-4
