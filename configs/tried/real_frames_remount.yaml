# A trial of the CPU training recipe (docs/recipe.md): configs/tried/real_frames.yaml with every training
# camera turned virtually by up to 5 deg per angle (data.remount_deg; the image warped by the turn's exact
# homography, the ground truth turned with it), stacked after it, from stage 11's weights. Result
# (2026-12-24, 512 steps, 35 min on 2 threads; docs/experiments.md): random rigs E_r 0.81 -> 0.65 deg
# (median E_t 7.64 -> 6.93 cm), held-out KITTI frames 0.53 deg / 7.7 cm, but KITTI-360 1.03 -> 1.95 deg.
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/recipe/stage7_resolution256.yaml --config configs/recipe/stage8_pose_weight.yaml \
#       --config configs/recipe/stage9_random_rigs.yaml --config configs/tried/real_frames.yaml \
#       --config configs/tried/real_frames_remount.yaml --model.init_from checkpoints/dxq_small_anyrig.ckpt \
#       --trainer.default_root_dir runs/tried/real_frames_remount
#
# Why: real KITTI frames mixed in (real_frames.yaml) improved held-out KITTI frames and hurt KITTI-360's
# rotation, as if the look of a real photograph had been learnt together with the one KITTI mount. Turned
# cameras give the real frames many mounts; whether that keeps the KITTI gain and removes the KITTI-360
# loss is what this run measured: it kept the first, not the second.
data:
  remount_deg: 5.0
