# the long preset's F3D model (seed 0), as reproduce builds it, for the bfloat16 comparison
preset: cpu
learner: {fe_nsample: 64}
train: {steps: 3000, lr_decay: 0.7, lr_decay_steps: 500, seed: 0}
