# Ablation "base" of the paper's Table 3 (= CFNet): flow loss only, no uncertainty,
# EPnP + RANSAC on the predicted correspondences at evaluation time.
#
#   dxq fit --config configs/kitti_odometry.yaml --config configs/kitti_odometry_base.yaml --data.root ...
model:
  inference:
    uncertainty: none
    pose_solver: epnp_ransac
  loss:
    pose_loss: false
trainer:
  default_root_dir: runs/kitti_odometry_base
