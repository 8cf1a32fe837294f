# The shipped model: the `cpu` preset trained on SynthShapes40's training categories (labels 0-19)
#   python -m metareg train --config metareg/pretrained/cpu_synthshapes.yaml --dataset synthshapes40 \
#       --out runs/pretrained --val-every 250 --val-limit 200
preset: cpu
train: {steps: 1500, lr_decay_steps: 500}
