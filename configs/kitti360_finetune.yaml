# Fine-tune a KITTI-odometry model on KITTI-360 sequence 0000 (the paper's "+1 epoch" /
# "+10 epochs" of Table 3), then test on the other sequences (as exp3_kitti360.yaml).
# Only the network weights are taken from the checkpoint: fresh optimizer and schedule.
#
#   dxq fit --config configs/kitti_odometry.yaml --config configs/kitti360_finetune.yaml \
#           --data.root /datasets/KITTI-360 --model.init_from runs/kitti_odometry/.../best.ckpt \
#           --trainer.max_epochs 10 --test_after_fit true
model:
  optim:
    lr: 3.0e-5
  init_from: null           # set to the KITTI-odometry checkpoint (required)
trainer:
  max_epochs: 1             # 1 or 10, as the paper
  default_root_dir: runs/kitti360_finetune
data:
  train:
    kind: kitti360
    sequences: ["2013_05_28_drive_0000_sync"]
    camera: image_00
  val:
    kind: kitti360
    sequences: ["2013_05_28_drive_0002_sync"]
    camera: image_00
    step: 20
  test:
    kind: kitti360
    sequences: ["2013_05_28_drive_0002_sync", "2013_05_28_drive_0003_sync", "2013_05_28_drive_0004_sync",
                "2013_05_28_drive_0005_sync", "2013_05_28_drive_0006_sync", "2013_05_28_drive_0007_sync",
                "2013_05_28_drive_0009_sync", "2013_05_28_drive_0010_sync"]
    camera: image_00
  image_size: [376, 1408]
