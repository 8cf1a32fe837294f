# The register tool's model: the `cpu` preset with the meta-learner, trained on SynthShapes40's
# training categories (labels 0-19) in users' poses (metareg.data.posed: rotations of either sign
# up to 45 degrees per axis, a quarter of the pairs small residuals of up to 5 degrees, independent
# samplings, crops, outliers and drift), so that a second application closes what the first left:
#   python -m metareg train --config metareg/pretrained/tool_synthshapes.yaml \
#       --dataset synthshapes40_posed --out runs/tool --val-every 500 --val-limit 200
preset: cpu
train: {steps: 6000, lr_decay_steps: 750, lr_decay: 0.7}
