# CI / smoke-test values: a sliver of the embedded data in notebooks/build/data.
data_root: notebooks/build/data
sizes: [2, 1]
