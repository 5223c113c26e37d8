# Exp.3 (scene and camera change): test a KITTI-odometry model on KITTI-360 test sequences
# (perspective camera image_00, 1408x376 rectified images).
#
#   dxq test --config configs/kitti_odometry.yaml --config configs/exp3_kitti360.yaml \
#            --data.test.root /datasets/KITTI-360 --ckpt_path BEST.ckpt
data:
  test:
    kind: kitti360
    sequences: ["2013_05_28_drive_0002_sync", "2013_05_28_drive_0003_sync", "2013_05_28_drive_0004_sync",
                "2013_05_28_drive_0005_sync", "2013_05_28_drive_0006_sync", "2013_05_28_drive_0007_sync",
                "2013_05_28_drive_0009_sync", "2013_05_28_drive_0010_sync"]
    camera: image_00
  image_size: [376, 1408]
trainer:
  devices: 1
  strategy: auto
  default_root_dir: runs/exp3_kitti360
