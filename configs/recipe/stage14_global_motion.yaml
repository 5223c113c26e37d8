# A trial stage 14 of the CPU training recipe (configs/recipe/recipe.yaml, an extra): stage 13's network
# grown with the global motion code (model.network.global_motion), trained 768 steps on stage 13's
# scenes in bfloat16, from stage 13's weights. Stacked like stage 13, with this file last.
#
# Why: on randomized rigs the network's flow after three refinement rounds is off by as much as the
# residual flow itself (median 2.9 / 4.3 px in u / v against a true residual of 2.9 / 3.7 px), and the
# errors are shared by the points of a frame: shuffled among the points, the same errors give 1.0 cm
# instead of 8.4 cm (docs/experiments.md, "Stage 14"). A motion shared by the whole image is what a
# 3x3 GRU at 1/8 resolution cannot infer from its neighbourhood. The code pools the motion features of
# the whole image and feeds them back to every pixel; it starts at zero, so the stage starts exactly
# where stage 13 ended.
trainer:
  max_steps: 768
  precision: bf16-mixed
model:
  network:
    global_motion: true
  optim:
    lr: 1.0e-4
