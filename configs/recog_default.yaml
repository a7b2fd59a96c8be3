# Default ShapeLSTM training: the shipped recog/default_model (docs/training.md).
#   recog-train --data /work/data/train_v3 --out runs/recog_default --config configs/recog_default.yaml
# ~16 min on 2 CPU cores (945 s of training, 2 torch threads, nothing else running).
kind: lstm
model:
  hidden_size: 128         # 1 layer of 128 beat 2 layers of 64 at equal wall time
  num_layers: 1
  neighbour_valves: false
  dropout: 0.0
  residual: true
window: 100                # frames (2 s at 50 Hz); 200-frame windows were no better
stride: 50
random_starts: true
burn_in: 0                 # learn the cold start too: the robot's recogniser starts from a zero state
batch_size: 32
lr: 0.003
min_lr: 0.0001
weight_decay: 0.0001
betas: [0.9, 0.99]
warmup_steps: 100
grad_clip: 1.0
max_steps: 7000
eval_interval: 500
patience: 6
min_delta: 0.001
loss: normalised
reading_noise: 0.0
resample_sensor: default   # fresh sensor noise and drift on the true lengths every epoch
resample_every: 1
seed: 0
threads: 2
device: auto
