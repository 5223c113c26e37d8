# A trial beyond stage 14: the RGB, depth and context encoders widened from (32, 32, 48, 64) to
# (32, 32, 64, 96) channels (stem, stages 1-3; model.network.size_config encoder_dims), then 256 steps on
# stage 14's scenes, in float32, peak lr 1e-4 again, from stage 14's weights (checkpoints/dxq_small_anyrig.ckpt),
# stacked like stage 14 (2026-12-25, two threads):
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/recipe/stage7_resolution256.yaml --config configs/recipe/stage8_pose_weight.yaml \
#       --config configs/recipe/stage9_random_rigs.yaml --config configs/recipe/stage13_bf16.yaml \
#       --config configs/recipe/stage14_wider_gru.yaml --config configs/tried/wider_encoders.yaml \
#       --model.init_from checkpoints/dxq_small_anyrig.ckpt --trainer.default_root_dir runs/tried/wider_encoders
#
# The narrower weights load widened so that the network computes the same at the first step (every new
# channel is read by nothing old; dxq_lightning/model/widen_encoders.py), so the run starts from stage 14.
#
# Why: the network underfits the randomized rigs (no gap between seen and unseen scenes), widening the GRU
# state (stage 14) helped a little, and more steps at stage 14's width traded one rig for another (the trial
# configs/tried/longer_wider.yaml, 640 steps). The encoders see every camera and LiDAR the rigs draw; at
# (32, 32, 48, 64) they are narrower than RAFT-small's (32, 32, 64, 96) at 1/4 and 1/8 resolution, where the
# correlation and the context are read. These are RAFT-small's widths; the layers at 1/2 resolution, the
# costly ones, stay as they were.
#
# Result (docs/experiments.md, "Wider encoders from stage 14"): on the tuning rigs (seed 9300, 96) E_t 8.12 cm
# (median 7.27) / E_r 0.70 deg against stage 14's 8.61 (7.17) / 0.77; the KITTI-like held-out set 4.03 / 0.19
# (4.01 / 0.19); real KITTI frames one at a time 9.74 cm (9.47, the start 9.47); KITTI-360 one at a time 23.0 cm
# against 14.3 (the start 9.4): not kept.
trainer:
  max_steps: 256
  precision: 32-true  # stage 13's bf16-mixed is emulated on a CPU without AVX512-BF16 or AMX: 20x slower there
model:
  network:
    size_config:  # replaces stage 14's whole: its GRU width is repeated
      hidden_dim: 128
      encoder_dims: [32, 32, 64, 96]
