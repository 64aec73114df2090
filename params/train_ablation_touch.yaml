# The touch ablation: the shipped model's recipe (params/train_tiny_head.yaml: budget, seeds, stages) on the
# handover_touch task, trained once per variant and evaluated on the same held-out episodes.
#   python -m benchmarks.ablation --recipe params/train_ablation_touch.yaml --run-dir runs/ablation --doc
# Each variant's model config is `model` with the keys under ablation.variants.<name> replaced.
model: tiny_head
seed: 3
threads: 2
# Training episodes: seeds seed0 .. seed0+count-1 (the demo bag is seed 0; the held-out episodes 20000+).
episodes: {count: 24, duration_s: 10.0, seed0: 1001, task: handover_touch}
dataset: {cameras: [head], val_fraction: 0.125, anchor_stride: 18}
stage0: {steps: 600, batch_size: 8, lr: 1.0e-3, weight_decay: 1.0e-4, grad_clip: 1.0}
stage1: {steps: 150, batch_size: 2, lr: 3.0e-4, weight_decay: 1.0e-4, grad_clip: null}
stage2: {steps: 400, batch_size: 4, lr: 3.0e-4, weight_decay: 1.0e-5, grad_clip: 1.0}
stage3: {steps: 800, batch_size: 4, lr: 3.0e-4, weight_decay: 1.0e-5, grad_clip: 1.0}
ablation:
  variants:
    full: {}                                              # the world model co-denoises (predicts) touch
    tactile_conditioning: {dit: {tactile_future_input: observed}}  # touch reaches the action expert, is not predicted
    vision_only: {tactile_mode: none}                     # no tactile views: cameras only, no stage 1
  # Held-out episodes (seeds disjoint from training) and the evaluation: anchors every `stride` frames, the
  # deployed initial action noise scale (params/stack.yaml).
  eval: {count: 8, duration_s: 10.0, seed0: 20000, task: handover_touch, stride: 9, noise_scale: 0.0}
