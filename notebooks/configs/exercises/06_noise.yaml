# "Try it", exercise by exercise: the parameters it changes, or `cell` for a short cell of the
# chapter (tagged exercise-<number>, run with the chapter). The tests run each parameter change
# over the tiny configuration.
1: {po_counts: [0, 4, 8, 16, 37]}
2: {di_keep: [2048, 1024, 512]}
3: {sweep_pairs: 25}
