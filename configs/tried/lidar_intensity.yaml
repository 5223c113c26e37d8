# A trial beyond stage 14: stage 14's network grown with the LiDAR intensity as a second input channel
# (model.network.lidar_intensity), then 384 steps on stage 14's scenes, in float32, peak lr 1e-4 again, from
# stage 14's weights (checkpoints/dxq_small_anyrig.ckpt), stacked like stage 14:
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/recipe/stage7_resolution256.yaml --config configs/recipe/stage8_pose_weight.yaml \
#       --config configs/recipe/stage9_random_rigs.yaml --config configs/recipe/stage13_bf16.yaml \
#       --config configs/recipe/stage14_wider_gru.yaml --config configs/tried/lidar_intensity.yaml \
#       --model.init_from checkpoints/dxq_small_anyrig.ckpt --trainer.default_root_dir runs/tried/lidar_intensity
#
# The weights without the intensity load with zero weights on its input channel (the first convolution of
# the depth and context encoders; dxq_lightning/model/widen_inputs.py), so the network computes what stage 14's
# did at the first step and the run starts from stage 14.
#
# Why: the network sees only the sparse inverse depth of the scan, and depth edges on vegetation mislead it (a
# hedge's silhouette is not the same curve from two viewpoints). The direct method's gradient-orientation term
# (docs/direct_calibration.md) found that LiDAR intensity edges (lane markings, kerbs, signs) against image
# edges have their optimum at the truth on every data set: a painted edge is the same curve from every
# viewpoint. The intensity is normalised per frame to its empirical CDF over the drawn pixels, so the
# synthetic LiDAR models' responses (gain, gamma) and a real sensor's scale all give the same channel.
#
# Its peers are stage 14 itself and two trials from it on the same scenes at the same peak lr:
# configs/tried/longer_wider.yaml (640 steps without the channel, bfloat16) and configs/tried/wider_encoders.yaml
# (256 steps, float32). Time: 13-15 s a step at two threads on an AMD EPYC with AVX2 (2026-12-25), so the 384 steps
# took 88 min there (the peer's 640 would have taken about 2.6 hours). Its first losses differ from stage 14's
# although the grown network computes the same: the difference is in the first batch, most likely because the
# extra parameters' random initialisation moves the random stream its perturbations are drawn from.
# Result (2026-12-25): not kept. Tuning rigs 8.22 (6.88) cm / 0.75 deg, KITTI-like 4.14 / 0.19, real KITTI 10.62 / 0.77
# (start 9.47), KITTI-360 17.43 / 0.54 (start 9.37): the rotation on the rig never seen improves, the translation
# does not (docs/experiments.md).
trainer:
  max_steps: 384
  precision: 32-true  # stage 13's bf16-mixed is emulated on a CPU without AVX512-BF16 or AMX: 20x slower there
model:
  network:
    lidar_intensity: true
