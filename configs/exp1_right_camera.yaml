# Exp.1 (camera change): test a KITTI-odometry model on sequence 00 with the RIGHT colour
# camera (image_3). K and the stereo baseline come from P3.
#
#   dxq test --config configs/kitti_odometry.yaml --config configs/exp1_right_camera.yaml \
#            --data.root /datasets/kitti/odometry/dataset --ckpt_path BEST.ckpt
data:
  test:
    kind: kitti_odometry
    sequences: ["00"]
    camera: image_3
trainer:
  devices: 1                # test on one device: DDP would pad the last batch with duplicates
  strategy: auto
  default_root_dir: runs/exp1_right_camera
