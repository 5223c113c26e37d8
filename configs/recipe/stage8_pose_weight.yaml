# Stage 8 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): stage 7's settings
# with the pose loss weighted 4x (model.loss.geodesic_weight 40 instead of 10), stacked on stage 4's
# and stage 7's configs, from stage 7's weights. Its export is checkpoints/dxq_small_synthetic.ckpt.
#
# Why: a longer run at stage 7's size (a trial, docs/experiments.md) lowered the flow error at the
# points by a fifth and bought no translation: what is left of E_t is a per-scene error in the flow
# that the pose layer reads as translation, and the flow loss (the mean pixel error) does not see it.
# The geodesic loss through the pose layer does, and it is the paper's point that it trains the flow
# and its uncertainty end to end; but at weight 10 its gradient on the stage-7 weights is about a
# tenth of the flow loss's (norms 16-23 against 87-215 on two training batches at 256 x 832, before
# the clip to 1). At 40 the two are of one size. The same 1,024 training scenes as stage 7 (seed 100,
# 256 x 832).
trainer:
  max_steps: 384
  val_check_interval: 128
model:
  loss:
    geodesic_weight: 40.0
  optim:
    lr: 1.0e-4
