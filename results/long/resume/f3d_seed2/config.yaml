preset: cpu
learner:
  architecture: flownet3d
  npoint:
  - 512
  - 128
  - 32
  - 8
  radius:
  - 1.5
  - 3.0
  - 6.0
  - 12.0
  nsample:
  - 16
  - 16
  - 8
  - 8
  sa_widths:
  - - 16
    - 16
    - 32
  - - 32
    - 32
    - 64
  - - 64
    - 64
    - 128
  - - 128
    - 128
    - 256
  fe_nsample: 64
  fe_widths:
  - 64
  - 64
  - 64
  up_nsample: 8
  up_mlp:
  - []
  - - 64
    - 64
    - 128
  - - 64
    - 64
    - 128
  up_mlp2:
  - - 128
    - 128
  - - 128
  - - 128
  fp_widths:
  - 128
  - 128
  head_widths:
  - 64
  - 3
  in_features: 0
meta:
  enabled: false
  latent_dim: 128
  encoder_widths:
  - 32
  - 32
  - 64
  recon_points: 512
  hyper_widths:
  - 128
  - 256
  - 256
  mode: factorized
  rank: 8
  meta_layers:
  - sa*
  - fe.*
  - su*
  full_max_params: 250000000
  pair_scale: false
  norm: batch
  theta2_warmup: 0
loss:
  flow_weight: 1.0
  cycle_weight: 0.0
  chamfer_weight: 0.0
  recon_weight: 1.0
  kl_weight: 0.001
  theta_weight: 0.0
train:
  num_points: 2048
  batch_size: 16
  lr: 0.001
  lr_decay: 0.7
  lr_decay_steps: 750
  steps: 4500
  seed: 2
  bn_freeze_step: 0
  pairing: one_to_one
chunk_bytes: 268435456
