# A trial beyond stage 14: the residual samples made translation-dominated, then 384 steps on stage 14's scenes,
# in float32, peak lr 1e-4 again, from stage 14's weights (checkpoints/dxq_small_anyrig.ckpt), stacked like stage 14:
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/recipe/stage7_resolution256.yaml --config configs/recipe/stage8_pose_weight.yaml \
#       --config configs/recipe/stage9_random_rigs.yaml --config configs/recipe/stage13_bf16.yaml \
#       --config configs/recipe/stage14_wider_gru.yaml --config configs/tried/translation_residuals.yaml \
#       --model.init_from checkpoints/dxq_small_anyrig.ckpt --trainer.default_root_dir runs/tried/translation_residuals
#
# Why: on the randomized rigs the network does not resolve the residual flow its later rounds see (the last
# round's flow error, about 3 px, is as large as the residual itself; docs/experiments.md, "The last round's
# flow"), and the residual left after the first round is mostly translation (0.97 deg but 9 cm on the tuning
# rigs). Since stage 4 half the samples are drawn from the residual range, but that range keeps +-1 deg per
# angle next to +-10 cm, and at the pixel budget one degree moves the image by about 8 px while 10 cm at 10 m
# moves it by about 5: the rotation still dominates the flow the loss supervises. Here the residual samples
# keep the full translation range and turn by at most +-0.25 deg (about 2 px), so that in half the samples the
# flow is mostly the depth-dependent parallax that carries the translation (stage 3's reasoning, carried to the
# translation). The other half keeps the full +-10 cm / +-5 deg start range that the first round sees.
#
# Its peers are stage 14 itself and the trials from it on the same scenes at the same peak lr:
# configs/tried/lidar_intensity.yaml (384 steps, float32, the same length), configs/tried/longer_wider.yaml
# (640 steps) and configs/tried/wider_encoders.yaml (256 steps). Time: 12-14 s a step at two threads on an AMD EPYC
# with AVX2 (2026-12-25), 84 min.
# Result (2026-12-25): not kept. Tuning rigs 8.41 (7.01) cm / 0.83 deg, KITTI-like 4.22 / 0.19, real KITTI 10.01 / 0.99
# (start 9.47 / 4.63), KITTI-360 13.62 / 0.59 (start 9.37): within the other trials' spread, the real KITTI rotation
# worse (docs/experiments.md).
trainer:
  max_steps: 384
  precision: 32-true  # stage 13's bf16-mixed is emulated on a CPU without AVX512-BF16 or AMX: 20x slower there
data:
  residual_fraction: 0.5
  residual_max_rotation_deg: 0.25
  residual_max_translation: 0.10
