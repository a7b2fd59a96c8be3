# Default ShapeLSTM training: the shipped recog/default_model (docs/training.md, "Recognition v2").
#   recog-train --data /work/data/rec2_v1 --out runs/recog_default --config configs/recog_default.yaml
kind: lstm
model:
  hidden_size: 128
  num_layers: 1
  neighbour_valves: false
  dropout: 0.0
  residual: true
  sigma: true              # per-node std (Gaussian NLL on the detached error), calibrated on val
window: 100                # frames (2 s at 50 Hz)
stride: 50
random_starts: true
burn_in: 0                 # learn the cold start too: the robot's recogniser starts from a zero state
batch_size: 32             # 3200 frames per step (the MLP configs use the same)
lr: 0.003
min_lr: 0.0001
weight_decay: 0.0001
betas: [0.9, 0.99]
warmup_steps: 100
grad_clip: 1.0
max_steps: 1500
eval_interval: 250
patience: 0
min_delta: 0.001
loss: normalised
sigma_weight: 1.0
reading_noise: 0.0
resample_sensor: default   # fresh sensor noise and drift on the true lengths every epoch
resample_every: 1
seed: 0
threads: 1                 # steady on a shared 2-core machine (docs/training.md, "Threads")
device: auto
