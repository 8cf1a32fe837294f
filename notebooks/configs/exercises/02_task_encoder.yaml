# "Try it", exercise by exercise: the parameters it changes, or `cell` for a short cell of the
# chapter (tagged exercise-<number>, run with the chapter). The tests run each parameter change
# over the tiny configuration.
1: {kl_weight: 1.0}
2: {latent_dims: [2, 128], v_show: 2}
3: cell
