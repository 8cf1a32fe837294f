# "Try it", exercise by exercise: the parameters it changes, or `cell` for a short cell of the
# chapter (tagged exercise-<number>, run with the chapter). The tests run each parameter change
# over the tiny configuration.
1: cell
2: cell
3: {pair_index: 5}
4: cell
