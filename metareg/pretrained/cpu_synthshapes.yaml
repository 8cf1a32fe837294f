# The shipped model: the `cpu` preset trained on SynthShapes40's training categories (labels 0-19)
# with the `quick` reproduction's schedule, so that Table 2 (--preset quick) reuses this very run:
#   python -m metareg train --config metareg/pretrained/cpu_synthshapes.yaml --dataset synthshapes40 \
#       --out runs/quick/synthshapes40/meta_v128 --val-every 150 --val-limit 200
preset: cpu
train: {steps: 600, lr_decay_steps: 200}
