# Stage 14 of the CPU training recipe (configs/recipe/recipe.yaml, docs/recipe.md): the GRU state widened
# from 64 to 128 channels (model.network.size_config hidden_dim), then stage 13 continued 768 steps on its own
# scenes, in bfloat16, from stage 13's weights. Stacked like stage 13, with this file last. Its export (stage
# 13's inference settings) is checkpoints/dxq_small_anyrig.ckpt. As run (2026-12-24), a plain `dxq fit` of the
# same stack with --model.init_from stage 13's weights into runs/tried/wider_gru.
#
# The narrower weights load widened so that the network computes the same at the first step (the new
# state channels start at zero; dxq_lightning/model/widen.py), so the run starts from stage 13's quality.
#
# Why: the small network underfits the randomized rigs. On 32 of its own training scenes (seed 1900, the
# first 32 of stage 13's) stage 13 reaches E_t 8.14 cm, on 32 tuning scenes of the same types (seed 9300)
# 7.32 cm: no gap between seen and unseen scenes, and the training loss is flat within a stage except
# where the learning rate falls. Two trials that changed the loss or added a pooled motion code, on the
# same scenes and at the same learning rate, were washes. The GRU state carries the motion hypothesis
# from one iteration to the next; at 64 channels it is half RAFT-small's 96 and a quarter of the paper's.
#
# Result (docs/experiments.md): against stage 13, the same on the held-out random rigs (E_t 7.93 against 7.91 cm),
# a little better on the tuning rigs (96 scenes each: 8.61 / 8.02 against 8.60 / 8.50 cm), the KITTI-like
# held-out set 4.01 against 4.21 cm, real KITTI frames one at a time 9.47 against 9.57 cm (the start 9.47) and
# KITTI-360 frames one at a time 14.3 against 21.5 cm. 1.33x the time of a step.
trainer:
  max_steps: 768
  precision: bf16-mixed
model:
  network:
    size_config:
      hidden_dim: 128
  optim:
    lr: 1.0e-4
