# A trial beyond stage 13 (not kept, 2026-12-24): stage 13's network grown with the global motion code
# (model.network.global_motion), trained 768 steps on stage 13's scenes in bfloat16, from stage 13's
# weights (checkpoints/dxq_small_anyrig.ckpt as shipped that day), stacked like stage 13:
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/recipe/stage7_resolution256.yaml --config configs/recipe/stage8_pose_weight.yaml \
#       --config configs/recipe/stage9_random_rigs.yaml --config configs/recipe/stage13_bf16.yaml \
#       --config configs/tried/global_motion.yaml --model.init_from checkpoints/dxq_small_anyrig.ckpt \
#       --trainer.default_root_dir runs/tried/global_motion
#
# Result (docs/experiments.md, "The last round's flow, and a global motion code"): a wash on the tuning
# rigs at the shipped inference settings (seed 9300: E_t 8.59 against stage 13's 8.01 cm; seed 1300:
# 7.06 against 7.42), so not shipped.
#
# Why: on randomized rigs the network's flow after three refinement rounds is off by as much as the
# residual flow itself (median 2.9 / 4.3 px in u / v against a true residual of 2.9 / 3.7 px), and the
# errors are shared by the points of a frame: shuffled among the points, the same errors give 1.0 cm
# instead of 8.5 cm (experiments/late_round_flow.py). A motion shared by the whole image is what a 3x3
# GRU at 1/8 resolution cannot infer from its neighbourhood. The code pools the motion features of the
# whole image and feeds them back to every pixel; it starts at zero, so the stage starts exactly where
# stage 13 ended.
trainer:
  max_steps: 768
  precision: bf16-mixed
model:
  network:
    global_motion: true
  optim:
    lr: 1.0e-4
