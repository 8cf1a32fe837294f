data_root: notebooks/build/data
sizes: [2, 1]
model_preset: tiny
latent_dims: [8, 16]
steps: 15
batch_size: 4
