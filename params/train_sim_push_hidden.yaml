# Touch in the closed loop on push_hidden (docs/sim.md): the shipped model's recipe (params/train_tiny_head.yaml:
# budget, seeds, stages; here with per-step action stats and 1.5 x the stage-3 steps) on the MuJoCo expert's
# push_hidden episodes, once per variant, then each variant and the scripted expert closed loop against sim_node on
# the same seeds.
#   python -m benchmarks.sim_ablation --recipe params/train_sim_push_hidden.yaml --run-dir runs/sim_push_hidden --doc
model: tiny_head
seed: 3
threads: 2
# Training episodes: the sim expert (dextacwam-sim-record), seeds seed0 .. seed0+count-1, each until the expert is
# done (about 5.6 s) or duration_s; the closed-loop seeds (30000+) are disjoint.
episodes: {source: sim, task: push_hidden, count: 32, duration_s: 10.0, seed0: 1001}
# per-step action stats (docs/architecture.md, 22 and 27): with one q01/q99 per dimension pooled over the 54 steps
# both variants started a chunk about 3 cm off the anchor on held-out windows (step-0 position error of the pushing
# hand 27 mm with touch, 28 mm without, as deployed; 1.6 mm for holding still), and in the closed loop the model with
# touch added a 2-4 cm offset again at every chunk, walking the hand out of the workspace
# a training window every 3 frames (1100 windows; 187 at every 18th): trained on every 18th frame only, the model with
# touch predicted the approach from an episode's frame 0 (left-hand error 21 mm over the chunk on held-out episodes)
# but from frame 1, where the closed loop makes its first request, a third of it (4.5 against 14 cm back by step 26,
# on a training episode's own recorded frames): it had learnt the windows, not the task
dataset: {cameras: [head], val_fraction: 0.125, anchor_stride: 3, action_norm: per_step}
stage0: {steps: 600, batch_size: 8, lr: 1.0e-3, weight_decay: 1.0e-4, grad_clip: 1.0}
stage1: {steps: 150, batch_size: 2, lr: 3.0e-4, weight_decay: 1.0e-4, grad_clip: null}
stage2: {steps: 400, batch_size: 4, lr: 3.0e-4, weight_decay: 1.0e-5, grad_clip: 1.0}
# stage 3 at 1.5 x the shipped recipe's 800 steps (as params/train_tiny_head_per_step.yaml): at 800 both variants
# were still underfit (action loss 0.26 on the training windows against 0.28 held out, still falling about 8 % per
# 80 steps)
# and the normalised action targets clipped to the deployed clip (inference action_clip 1.5): unclipped, rare fingertip
# force spikes (up to 2700 in per-step units) held 99 % of the targets' squared sum (train.stages.clip_targets)
stage3: {steps: 1200, batch_size: 4, lr: 3.0e-4, weight_decay: 1.0e-5, grad_clip: 1.0, target_clip: 1.5}
ablation:
  variants:
    full: {}                          # cameras and touch
    vision_only: {tactile_mode: none}  # cameras only, no stage 1
  # real time, and simulated time at 0.3 x (the latency of a machine about 3 x faster; every node on sim_node's /clock)
  # and lock-step at a latency of 0.3 s (--conditions lockstep): every chunk plays 0.3 s of simulated time after its
  # observation, whatever the machine (docs/sim.md "Lock-step")
  # every variant samples its chunks from noise (noise_scale 1, the paper's sampling) instead of the stack's default
  # zero-noise start: on the 4 held-out episodes the model with touch started from zero noise predicted the pushing
  # hand 221 mm off the expert over its first chunk (frame 0) and 102 mm at frame 15, against 25 and 36 mm sampled
  # from noise (seed 100; 28 against 28 mm at frame 60)
  closed_loop: {task: push_hidden, episodes: 20, seed: 30000, max_s: 12.0, real_time_factor: [1.0, 0.3], lockstep_s: 0.3,
                flags: [-p, "inference_node:noise_scale:=1.0"]}
  stack_variants:                      # a trained variant again, with other dextacwam-sim-eval flags
    # vision_only: the variant that succeeds at real time, so that the stack setting can make a difference. At real
    # time its obs->chunk (about 0.34 s, 10 ticks) is the synchronous client's pause per chunk; the synchronous client
    # also runs at 0.3 x, where that pause is about 3 ticks of simulated time
    vision_only_synchronous: {variant: vision_only, flags: [--synchronous], real_time_factor: [1.0, 0.3], lockstep_s: 0.3}  # the authors' infer-then-play client
    # real-time chunking at chunk switches, with Black et al.'s guidance (rtc.method guidance) and with the default
    # soft-mask inpainting (docs/executor.md §14.6)
    vision_only_rtc: {variant: vision_only, flags: [--switch-policy, rtc, -p, "inference_node:rtc.method:=guidance"], real_time_factor: 1.0}
    vision_only_rtc_inpaint: {variant: vision_only, flags: [--switch-policy, rtc], real_time_factor: 1.0}
    vision_only_naive: {variant: vision_only, flags: [--switch-policy, naive], real_time_factor: 1.0}  # switch at once, no blend
    # the next inference only when the deadline needs it (no regular replan every 0.9 s): each chunk plays about
    # 54 - margin - latency steps, as much of it as the synchronous client plays, without its pauses
    vision_only_deadline: {variant: vision_only, flags: [-p, "inference_node:scheduler.max_replan_period_s:=0.0"], real_time_factor: 1.0}
    # rtc with the guidance clip at 2, where the open-loop prefix error was smallest (docs/executor.md §14.5)
    vision_only_rtc_beta2: {variant: vision_only, flags: [--switch-policy, rtc, -p, "inference_node:rtc.method:=guidance", -p, "inference_node:rtc.beta:=2.0"], real_time_factor: 1.0}
