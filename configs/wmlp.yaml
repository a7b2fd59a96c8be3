# Window-MLP ablation: the MLP on a stack of the last 10 frames (a temporal convolution of kernel
# 10, 0.2 s), same budget as the LSTM (3200 scored frames per step).
#   recog-train --data /work/data/rec2_v1 --out runs/wmlp --config configs/wmlp.yaml
kind: mlp
model:
  hidden_size: 256
  num_layers: 2
  dropout: 0.0
  sigma: true
  history: 10
window: 49             # 9 frames of true history before the 40 scored ones
stride: 20
burn_in: 9
batch_size: 80         # 80 x 40 = 3200 scored frames per step
lr: 0.002
min_lr: 0.0001
weight_decay: 0.0001
warmup_steps: 100
grad_clip: 1.0
max_steps: 1500
eval_interval: 250
patience: 0
resample_sensor: default
seed: 0
threads: 1
