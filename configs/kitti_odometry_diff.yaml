# Ablation "+ differentiable loss" of the paper's Table 3: flow loss + geodesic loss through
# the differentiable Gauss-Newton layer, no uncertainty (all points weighted equally).
#
#   dxq fit --config configs/kitti_odometry.yaml --config configs/kitti_odometry_diff.yaml --data.root ...
model:
  inference:
    uncertainty: none
    pose_solver: gauss_newton
  loss:
    pose_loss: true
trainer:
  default_root_dir: runs/kitti_odometry_diff
