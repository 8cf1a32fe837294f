# "Try it", exercise by exercise: the parameters it changes, or `cell` for a short cell of the
# chapter (tagged exercise-<number>, run with the chapter). The tests run each parameter change
# over the tiny configuration.
1: {split: val, categories: [1, 7, 9, 16]}
2: {ranks: [1, 4, 16, 64, 256, 1024]}
3: cell
