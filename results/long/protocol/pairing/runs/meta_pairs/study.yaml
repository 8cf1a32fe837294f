preset: cpu
train:
  lr_decay: 1.0
  steps: 2000
learner:
  fe_nsample: 64
loss:
  cycle_weight: 0.0
