reproduction: tiny
data_root: notebooks/build/data
runs: notebooks/build/runs
results: notebooks/build/results
checkpoint: ""
nsfp_iterations: 5
