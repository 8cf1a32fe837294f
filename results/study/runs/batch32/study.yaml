preset: cpu
train:
  lr_decay: 1.0
  steps: 1000
  batch_size: 32
