data_root: notebooks/build/data
sizes: [2, 1]
