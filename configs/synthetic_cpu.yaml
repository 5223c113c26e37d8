# The embedded default and the README's main job: no dataset, no GPU, no download.
# Generates procedural LiDAR-camera street scenes (dxq_lightning.data.synthetic), trains the
# small DXQ-Net on the CPU, tests it on held-out scenes and prints the paper-format table.
#
#   dxq fit --config configs/synthetic_cpu.yaml
#
# The training scenes are generated once (~30 s) and cached under runs/synthetic_cpu/data;
# validation and test scenes are generated on the fly from their own seeds (held out).
# The test report (table, per-frame CSV, CDF plots) lands in the run's log folder.
#
# Differences from the paper's recipe, all for a short CPU run (README, "Status"):
#   - the small network (1.5 M parameters) at 128 x 416 with 6 GRU iterations;
#   - beta-NLL (nll_beta: 1) so the flow gets the plain L1 gradient while sigma is learnt;
#   - a Gaussian prior on the pose correction in the Gauss-Newton layer (pose_prior_strength):
#     the flow of a few minutes of CPU training is too noisy to observe the translation,
#     and without the prior its errors leak into the translation estimate. At strength 1 the prior
#     also caps the translation correction at about a third, even for perfect flow
#     (benchmarks/pose_layer_oracle.py); a model with good flow should use 0 to 0.1;
#   - learning rate 4e-4 instead of 3e-5 (hundreds of steps, not 80 epochs).
#
# Every scene's true camera is turned by N(0, 3 deg) per axis about the nominal rig
# (rig_rotation_deg: 3). With a nearly fixed rig (the generator's default 0.6 deg, like KITTI) the
# network learns that one extrinsic and reads roll and pitch errors off the LiDAR's scan pattern,
# without looking at the image (README, "Status"; benchmarks/image_swap_control.py). The test scenes
# vary the same way, so the table measures matching against the image, not memory of a rig.
seed_everything: 0
test_after_fit: true
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 5
  gradient_clip_val: 1.0
  log_every_n_steps: 10
  num_sanity_val_steps: 0
  default_root_dir: runs/synthetic_cpu
model:
  size: small
  iterations: 6
  corr: all_pairs
  uncertainty: laplace
  nll_beta: 1.0
  pose_loss: true
  pose_weight: 10.0
  pose_prior_strength: 1.0
  gn_iterations: 10
  gate_threshold: 0.5
  lr: 4.0e-4
  weight_decay: 4.0e-4
  pct_start: 0.05
  panel_every_n_steps: 100
data:
  train:
    kind: synthetic
    num_frames: 256
    seed: 100
    render_size: [128, 416]
    scan: fov
    rig_rotation_deg: 3.0
    root: runs/synthetic_cpu/data/train   # cache: generated once, reused by later runs
  val:
    kind: synthetic
    num_frames: 16
    seed: 200
    render_size: [128, 416]
    scan: fov
    rig_rotation_deg: 3.0
  test:
    kind: synthetic
    num_frames: 32
    seed: 300
    render_size: [128, 416]
    scan: fov
    rig_rotation_deg: 3.0
  image_size: [128, 416]
  max_translation: 0.10
  max_rotation_deg: 5.0
  test_seed: 0
  max_points: 6000
  batch_size: 4
  num_workers: 0
