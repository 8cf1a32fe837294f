data_root: notebooks/build/data
sizes: [2, 1]
runs: notebooks/build/runs
model_preset: tiny
steps: 8
batch_size: 4
lr_decay_steps: 4
val_every: 4
val_limit: 4
resume_steps: 4
demo_steps: 4
