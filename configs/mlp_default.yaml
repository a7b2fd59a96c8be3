# MLP baseline (frame by frame, no memory): the shipped recog/default_mlp.  Same data, normaliser,
# loss, uncertainty head, augmentation, optimiser and training frames per step (3200) as the LSTM.
#   recog-train --data /work/data/rec2_v1 --out runs/mlp_default --config configs/mlp_default.yaml
kind: mlp
model:
  hidden_size: 256
  num_layers: 2
  dropout: 0.0
  sigma: true
window: 20             # the MLP has no memory: short windows, many of them
stride: 10
burn_in: 0
batch_size: 160        # 160 x 20 = 3200 frames per step, as the LSTM's 32 x 100
lr: 0.002
min_lr: 0.0001
weight_decay: 0.0001
warmup_steps: 100
grad_clip: 1.0
max_steps: 1500
eval_interval: 250
patience: 0
resample_sensor: default   # fresh sensor noise/drift on the true lengths every epoch (as for the LSTM)
seed: 0
threads: 1
