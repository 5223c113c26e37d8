# Held-out randomized rigs for `dxq test`: 64 synthetic street scenes whose camera, LiDAR and mount are
# drawn per frame (40-120 deg cameras of aspect 4:3 to 4:1, seven LiDAR models of 16 to 128 beams, mounts
# facing every way; docs/synthetic.md), scene seed 9100, used by no training, validation or tuning set.
# Each image is seen whole at its own aspect at 256 x 832's pixel count; the extrinsic is perturbed by a
# fixed uniform +-10 cm / +-5 deg per axis. Stacked on the base config:
#
#   dxq test --config configs/synthetic_cpu.yaml --config configs/random_rigs_test.yaml \
#       --ckpt_path checkpoints/dxq_small_anyrig.ckpt --model.pose_layer.prior_strength 1 \
#       --model.pose_layer.huber_delta 3
#
# (the base config's inference settings override a checkpoint's; the two options restore the shipped
# random-rig file's). The same scenes and starts as experiments/random_rigs.py, which adds the tables by
# rig family: both give E_t 9.69 -> 7.91 cm, E_r 4.66 -> 0.70 deg for that file (2026-12-24).
data:
  test:
    kind: synthetic
    num_frames: 64
    seed: 9100
    scan: fov
    rig: random
    render_size: [256, 832]   # not used by random rigs (each draws its own size)
    pixel_budget: 212992
    rig_rotation_deg: 3.0
  pixel_budget: 212992
  test_seed: 7
