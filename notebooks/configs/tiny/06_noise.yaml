reproduction: tiny
data_root: notebooks/build/data
runs: notebooks/build/runs
results: notebooks/build/results
sweep_pairs: 2
gd_stds: [0.0, 0.05]
di_keep: [2048, 1536]
po_counts: [0, 148]
