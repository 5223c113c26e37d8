# Exp.2 (scene change): test a KITTI-odometry model on the KITTI object (detection)
# training split, left camera, full scans.
#
#   dxq test --config configs/kitti_odometry.yaml --config configs/exp2_kitti_object.yaml \
#            --data.test.root /datasets/kitti/object --ckpt_path BEST.ckpt
data:
  test:
    kind: kitti_object
    split: training
    velodyne: velodyne
    camera: image_2
trainer:
  devices: 1
  strategy: auto
  default_root_dir: runs/exp2_kitti_object
