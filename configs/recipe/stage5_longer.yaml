# Stage 5 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): stage 4's settings
# again, stacked on it, from stage 4's weights, for 512 more steps (stage 4's validation curve was
# still falling).
#
# Only the step count and the run folder differ from stage 4 (a fresh one-cycle schedule at the
# same peak: its first steps undo part of stage 4, then it gains; stage 6 halves the peak).
trainer:
  max_steps: 512
