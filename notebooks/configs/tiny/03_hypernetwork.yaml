data_root: notebooks/build/data
sizes: [2, 1]
checkpoint: ""
model_preset: tiny
fallback_steps: 6
runs: notebooks/build/runs
pairs_per_category: 1
