# "Try it", exercise by exercise: the parameters it changes, or `cell` for a short cell of the
# chapter (tagged exercise-<number>, run with the chapter). The tests run each parameter change
# over the tiny configuration.
1: {demo_steps: 300}
2: {cycle_weight: 0.0}
3: cell
