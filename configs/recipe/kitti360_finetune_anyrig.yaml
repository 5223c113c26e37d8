# The KITTI-360 fine-tune (configs/recipe/kitti360_finetune.yaml) of the random-rig model: stacked on
# it, so that every image is seen whole at its own aspect at the model's training pixel count, as the
# random-rig model was trained (KITTI-360's 1408 x 376 -> 240 x 896), instead of cropped to 256 x 832.
#
#   python -m dxq_lightning.training.recipe --stage kitti360_finetune_anyrig -- --data.root ../shared/data/kitti360
#
# Test the export with the model's own pose prior (its settings, not the base config's):
#   dxq test --config configs/synthetic_cpu.yaml --config configs/recipe/kitti360_finetune.yaml \
#       --config configs/recipe/kitti360_finetune_anyrig.yaml --data.root ../shared/data/kitti360 \
#       --ckpt_path runs/recipe/kitti360_finetune_anyrig/weights.ckpt --model.pose_layer.prior_strength 1
data:
  pixel_budget: 212992
model:
  network:
    size_config:
      hidden_dim: 128  # the random-rig model's GRU state (stage 14): its weights fit only this network
