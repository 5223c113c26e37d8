# A trial beyond stage 14: stage 14's wider network (GRU state 128 channels) continued 640 steps on the same
# scenes, in bfloat16, peak lr 1e-4 again, from stage 14's weights (checkpoints/dxq_small_anyrig.ckpt), stacked
# like stage 14 (2026-12-25, 85 min at one thread beside a direct-method benchmark):
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/recipe/stage7_resolution256.yaml --config configs/recipe/stage8_pose_weight.yaml \
#       --config configs/recipe/stage9_random_rigs.yaml --config configs/recipe/stage13_bf16.yaml \
#       --config configs/recipe/stage14_wider_gru.yaml --config configs/tried/longer_wider.yaml \
#       --model.init_from checkpoints/dxq_small_anyrig.ckpt --trainer.default_root_dir runs/tried/longer_wider
#
# Why: stage 14's validation error was still falling when its learning rate ran out, and the network
# underfits its training scenes (no gap between seen and unseen scenes), so more steps at the same width
# were the cheapest lever left.
#
# Result (docs/experiments.md, "Stage 14 trained longer"): on the randomized rigs a little better in the mean
# (held out, seed 9100: E_t 7.55 against 7.93 cm, median 6.79 against 6.85; tuning seed 9300: 8.39 against
# 8.61, median 7.40 against 7.17), worse on the KITTI-like held-out set (4.27 against 4.01 cm) and on real
# KITTI frames one at a time (10.92 against 9.47 cm, above the start), better on KITTI-360 frames one at a
# time (13.41 against 14.28 cm, still above the start of 9.37): not shipped.
trainer:
  max_steps: 640
