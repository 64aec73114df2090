# The shipped CPU model: recorder episodes -> dataset -> stages 0-3 for the tiny_head config (the demo's).
#   dextacwam-train-recipe params/train_tiny_head.yaml --run-dir runs/tiny_head --out models/dextacwam_tiny_head.safetensors
# Budget: at most 60 min on a 2-core CPU (docs/training.md, "The CPU recipe", for what is traded against the paper).
model: tiny_head
seed: 3
threads: 2
# Training episodes: seeds seed0 .. seed0+count-1. The bundled demo bag is seed 0; evaluation episodes use 20000+.
episodes: {count: 24, duration_s: 10.0, seed0: 1001, task: handover}
dataset: {cameras: [head], val_fraction: 0.125, anchor_stride: 18}
# Learning rates are above the paper's (which fine-tune pretrained weights): here every part starts from
# scratch and a stage runs for hundreds, not thousands, of steps. Warm-up min(1000, 10 % of the steps).
stage0: {steps: 600, batch_size: 8, lr: 1.0e-3, weight_decay: 1.0e-4, grad_clip: 1.0}
stage1: {steps: 150, batch_size: 2, lr: 3.0e-4, weight_decay: 1.0e-4, grad_clip: null}
stage2: {steps: 400, batch_size: 4, lr: 3.0e-4, weight_decay: 1.0e-5, grad_clip: 1.0}
stage3: {steps: 800, batch_size: 4, lr: 3.0e-4, weight_decay: 1.0e-5, grad_clip: 1.0}
