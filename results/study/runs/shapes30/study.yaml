preset: cpu
train:
  lr_decay: 1.0
  steps: 2000
