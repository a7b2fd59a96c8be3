# MLP baseline (frame by frame, no memory) for the comparison in docs/training.md: same data,
# normaliser, loss, augmentation and optimiser as the LSTM; a comparable number of training frames.
# recog-train --data /work/data/train_v3 --out runs/mlp_default --config configs/mlp_default.yaml
kind: mlp
model:
  hidden_size: 256
  num_layers: 2
  dropout: 0.0
window: 20             # the MLP has no memory: short windows, many of them
stride: 10
burn_in: 0
batch_size: 64
lr: 0.002
min_lr: 0.0001
weight_decay: 0.0001
warmup_steps: 100
grad_clip: 1.0
max_steps: 12000
eval_interval: 500
patience: 8
resample_sensor: default   # fresh sensor noise/drift on the true lengths every epoch (as for the LSTM)
seed: 0
threads: 1
