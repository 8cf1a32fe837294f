# "Try it", exercise by exercise: the parameters it changes, or `cell` for a short cell of the
# chapter (tagged exercise-<number>, run with the chapter). The tests run each parameter change
# over the tiny configuration.
1: {nsfp_iterations: 1000}
2: {rotation_deg: [60.0, 0.0, 0.0]}
3: {noise_mm: 5.0}
4: cell
