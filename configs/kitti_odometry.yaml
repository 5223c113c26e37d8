# DXQ-Net as in the paper (full model: differentiable pose loss + quality-aware uncertainty).
# KITTI odometry: sequences 01-21 train, 00 test, left colour camera (image_2),
# perturbations +-10 cm / +-5 deg, 12 GRU iterations, AdamW 3e-5 / wd 4e-4, OneCycle,
# 80 epochs, total batch 32 = 4 GPUs x 8 with DDP.
#
#   dxq fit  --config configs/kitti_odometry.yaml --data.root /datasets/kitti/odometry/dataset
#   dxq test --config configs/kitti_odometry.yaml --data.root ... --ckpt_path runs/kitti_odometry/.../best.ckpt
seed_everything: 0
trainer:
  accelerator: gpu
  devices: 4
  num_nodes: 1
  strategy: ddp
  precision: 32-true        # 16-mixed / bf16-mixed work too: the pose layer runs in float64 anyway
  max_epochs: 80
  gradient_clip_val: 1.0
  log_every_n_steps: 50
  default_root_dir: runs/kitti_odometry
model:
  network:
    size: paper
    iterations: 12
    corr: all_pairs           # on_demand: same numbers, no O((HW)^2) correlation volume
    radius: 4
  pose_layer:
    iterations: 10
  inference:
    uncertainty: laplace
    pose_solver: gauss_newton
    gate_threshold: 0.5
  loss:
    pose_loss: true
    flow_weight: 1.0
    geodesic_weight: 10.0
    gamma: 0.8
  optim:
    lr: 3.0e-5
    weight_decay: 4.0e-4
    pct_start: 0.05
  panel_every_n_steps: 1000
data:
  train:
    kind: kitti_odometry
    sequences: ["01", "02", "03", "04", "05", "06", "07", "08", "09", "10", "11",
                "12", "13", "14", "15", "16", "17", "18", "19", "20", "21"]
    camera: image_2
  val:
    kind: kitti_odometry
    sequences: ["00"]
    camera: image_2
    step: 10                # every 10th frame of 00 for validation during training
  test:
    kind: kitti_odometry
    sequences: ["00"]
    camera: image_2
  image_size: [376, 1248]
  max_translation: 0.10
  max_rotation_deg: 5.0
  test_seed: 0
  batch_size: 8             # per GPU: 4 x 8 = 32
  num_workers: 8
