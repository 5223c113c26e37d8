# A trial beyond stage 13: the GRU state widened from 64 to 128 channels (model.network.size_config
# hidden_dim), then stage 13 continued 768 steps on its own scenes, in bfloat16, from stage 13's weights
# (checkpoints/dxq_small_anyrig.ckpt), stacked like stage 13:
#
#   dxq fit --config configs/synthetic_cpu.yaml --config configs/recipe/stage4_resolution192.yaml \
#       --config configs/recipe/stage7_resolution256.yaml --config configs/recipe/stage8_pose_weight.yaml \
#       --config configs/recipe/stage9_random_rigs.yaml --config configs/recipe/stage13_bf16.yaml \
#       --config configs/tried/wider_gru.yaml --model.init_from checkpoints/dxq_small_anyrig.ckpt \
#       --trainer.default_root_dir runs/tried/wider_gru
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
trainer:
  max_steps: 768
  precision: bf16-mixed
model:
  network:
    size_config:
      hidden_dim: 128
  optim:
    lr: 1.0e-4
