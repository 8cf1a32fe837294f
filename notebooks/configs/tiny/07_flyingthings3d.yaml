reproduction: tiny
data_root: notebooks/build/data
runs: notebooks/build/runs
results: notebooks/build/results
# the tiny reproduction's 6 training scenes leave no validation scene (every 10th is held out)
scene_sizes: [10, 3]
