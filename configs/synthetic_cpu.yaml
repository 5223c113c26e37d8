# The embedded default: procedural LiDAR-camera street scenes (dxq_lightning.data.synthetic), the
# small DXQ-Net at 256 x 832 (the shipped model's size), and a held-out test set. No dataset, no GPU,
# no download.
#
# Test the shipped model on the held-out scenes (1.5-2.7 min on 2 cores):
#
#   dxq test --config configs/synthetic_cpu.yaml --ckpt_path checkpoints/dxq_small_synthetic.ckpt
#
# The shipped model was trained from scratch by the recipe (configs/recipe/recipe.yaml, docs/recipe.md:
# `python -m dxq_lightning.training.recipe`, hours on 2 CPU cores), which stacks stage configs on this
# file: stages 1-3 at 128 x 416, stages 4-6 at 192 x 624, stages 7-8 at 256 x 832. On its own,
# `dxq fit --config configs/synthetic_cpu.yaml` is a short from-scratch run (5 epochs of 256 scenes
# cached under runs/synthetic_cpu/data), too short to learn the horizontal flow; it has not been
# timed at this size.
#
# Differences from the paper's recipe, all for CPU-scale training (docs/design.md §8):
#   - the small network (1.5 M parameters) at 256 x 832 with 6 GRU iterations (stages 1-3 of the
#     recipe at 128 x 416, stages 4-6 at 192 x 624);
#   - every LiDAR point in view (data.max_points: null) and a 3 x 3 depth max filter
#     (network.depth_dilation): a random subset of a few thousand points makes the depth image speckle;
#   - beta-NLL (loss.nll_beta: 1) so the flow gets the plain L1 gradient while sigma is learnt;
#   - an auxiliary cross-entropy on the correlation (loss.feature_weight), which teaches the
#     encoders to match directly;
#   - a weak Gaussian prior on the pose correction (pose_layer.prior_strength; stage 2 trains with
#     0.1, inference uses 0.3, chosen on the validation scenes with experiments/pose_layer_oracle.py):
#     it steadies the translation of noisy flow; at 1 it would cap the translation correction at
#     about a third even for perfect flow;
#   - inference.inference_weighting: weighted: the pose layer weights the points by 1/sigma^2 at
#     inference too, as in training, instead of the paper's 0.5 gate (better on the validation scenes);
#   - inference.refinement_rounds: 4: evaluation runs the network again from each round's estimate
#     (stages 3-7 of the recipe train on such residual errors, data.residual_fraction;
#     chosen on the validation scenes: each round lowers E_t a little, mostly the lateral axis);
#   - learning rate 4e-4 instead of 3e-5 (thousands of steps, not 80 epochs);
#   - the geodesic loss weighted 10 (loss.geodesic_weight; the paper gives none), 40 from the
#     recipe's stage 8 on, where its gradient matches the flow loss's.
#
# Every scene's true camera is turned by N(0, 3 deg) per axis about the nominal rig
# (rig_rotation_deg: 3). With a nearly fixed rig (the generator's default 0.6 deg, like KITTI) the
# network learns that one extrinsic and reads roll and pitch errors off the LiDAR's scan pattern,
# without looking at the image (docs/experiments.md; experiments/image_swap_control.py). The test
# scenes vary the same way, so the table measures matching against the image, not memory of a rig.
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
  network:
    size: small
    iterations: 6
    corr: all_pairs
    depth_dilation: 3
  pose_layer:
    prior_strength: 0.3        # the shipped model's inference setting (stage 2 trains with 0.1)
    iterations: 10
  inference:
    uncertainty: laplace
    inference_weighting: weighted   # GN weights 1/sigma^2 at inference too, as in training
    refinement_rounds: 4            # evaluation: three more rounds, each from the previous estimate
    gate_threshold: 0.5
  loss:
    nll_beta: 1.0
    pose_loss: true
    geodesic_weight: 10.0
    feature_weight: 0.5
  optim:
    lr: 4.0e-4
    weight_decay: 4.0e-4
    pct_start: 0.05
  panel_every_n_steps: 100
data:
  train:
    kind: synthetic
    num_frames: 256
    seed: 100
    render_size: [256, 832]
    scan: fov
    rig_rotation_deg: 3.0
    root: runs/synthetic_cpu/data/train_256x832   # cache: generated once, reused by later runs
  val:
    kind: synthetic
    num_frames: 16
    seed: 200
    render_size: [256, 832]
    scan: fov
    rig_rotation_deg: 3.0
  test:
    kind: synthetic
    num_frames: 32
    seed: 300
    render_size: [256, 832]
    scan: fov
    rig_rotation_deg: 3.0
  image_size: [256, 832]
  max_translation: 0.10
  max_rotation_deg: 5.0
  test_seed: 0
  max_points: null
  batch_size: 4
  num_workers: 0
