# Candidate, not shipped: the shipped recipe (train_tiny_head.yaml) with per-step action stats and 1200 stage-3 steps.
#   dextacwam-train-recipe params/train_tiny_head_per_step.yaml --run-dir runs/tiny_head_per_step --out runs/tiny_head_per_step/final.safetensors
# Measured against the shipped model in docs/results.md ("Chunk shape") and docs/benchmarks.md ("Demo"): chunk starts
# move from about 12 cm to 1 cm off the anchor, but the demo's clamped share does not fall (docs/architecture.md, 22).
model: tiny_head
seed: 3
threads: 2
# Training episodes: seeds seed0 .. seed0+count-1. The bundled demo bag is seed 0; evaluation episodes use 20000+.
episodes: {count: 24, duration_s: 10.0, seed0: 1001, task: handover}
dataset: {cameras: [head], val_fraction: 0.125, anchor_stride: 18, action_norm: per_step}
# Learning rates are above the paper's (which fine-tune pretrained weights): here every part starts from
# scratch and a stage runs for hundreds, not thousands, of steps. Warm-up min(1000, 10 % of the steps).
stage0: {steps: 600, batch_size: 8, lr: 1.0e-3, weight_decay: 1.0e-4, grad_clip: 1.0}
stage1: {steps: 150, batch_size: 2, lr: 3.0e-4, weight_decay: 1.0e-4, grad_clip: null}
stage2: {steps: 400, batch_size: 4, lr: 3.0e-4, weight_decay: 1.0e-5, grad_clip: 1.0}
stage3: {steps: 1200, batch_size: 4, lr: 3.0e-4, weight_decay: 1.0e-5, grad_clip: 1.0}
