# An optional step after the recipe: fine-tune the shipped synthetic model on real frames, KITTI-360
# frames 0-7 of the sample drive, validated and tested on frames 8-14 (three fixed perturbations
# each). A CPU-sized version of configs/kitti360_finetune.yaml (checkpoints/README.md, "Real frames"):
#
#   python -m dxq_lightning.training.recipe --stage kitti360_finetune -- --data.root ../shared/data/kitti360
#
# which runs `dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/kitti360_finetune.yaml
# --model.init_from checkpoints/dxq_small_synthetic.ckpt` into runs/recipe/kitti360_finetune.
# Point --data.root at any KITTI-360 root; on the full dataset, set the sequences and drop the
# start / stop of the sample drive.
trainer:
  max_epochs: 20
  val_check_interval: null
  check_val_every_n_epoch: 5
test_after_fit: true
model:
  optim:
    lr: 1.0e-4
  panel_every_n_steps: 0
data:
  train:
    kind: kitti360
    root: null   # the base config's synthetic cache is not a KITTI-360 root: use --data.root
    sequences: ["2013_05_28_drive_unknown_sync"]
    camera: image_00
    stop: 8
  val:
    kind: kitti360
    sequences: ["2013_05_28_drive_unknown_sync"]
    camera: image_00
    start: 8
  test:
    kind: kitti360
    sequences: ["2013_05_28_drive_unknown_sync"]
    camera: image_00
    start: 8
    repeat: 3
