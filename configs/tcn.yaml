# Temporal-convolution ablation (issue 13): 5 residual levels of causal convolutions, kernel 3,
# dilations 1-16 (receptive field 63 frames, 1.26 s), 64 channels: 87k weights (LSTM 86k, MLP 85k); the LSTM's data, windows,
# loss, heads, augmentation and budget (1500 steps of 3200 frames).
#   recog-train --data /work/data/rec2_v1 /work/data/rec6 --out runs/tcn --config configs/tcn.yaml
kind: tcn
model:
  hidden_size: 64
  levels: 5
  dropout: 0.0
  residual: true
  sigma: true
window: 100
stride: 50
random_starts: true
burn_in: 0
batch_size: 32
lr: 0.002
min_lr: 0.0001
weight_decay: 0.0001
betas: [0.9, 0.99]
warmup_steps: 100
grad_clip: 1.0
max_steps: 1500
eval_interval: 250
patience: 0
loss: normalised
sigma_weight: 1.0
resample_sensor: default
seed: 0
threads: 1
