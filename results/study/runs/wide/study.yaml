preset: cpu
train:
  lr_decay: 1.0
  steps: 2000
learner:
  sa_widths:
  - - 32
    - 32
    - 64
  - - 64
    - 64
    - 128
  - - 128
    - 128
    - 256
  - - 256
    - 256
    - 512
  fe_widths:
  - 128
  - 128
  - 128
  up_mlp:
  - []
  - - 128
    - 128
    - 256
  - - 128
    - 128
    - 256
  up_mlp2:
  - - 256
    - 256
  - - 256
  - - 256
  fp_widths:
  - 256
  - 256
  head_widths:
  - 128
  - 3
