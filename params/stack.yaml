# ROS 2 parameters of every stack node (bring-up and launch pass this file to each process).
# Topic names, rates and layouts come from params/layout.yaml; these are the tunables.
/**:
  ros__parameters:
    latency_window: 300          # samples per sliding latency window
    switch_policy: blend         # chunk switches, read by inference_node and executor_node alike: naive | blend | rtc (docs/executor.md §14.5)

# The CPU demo runs the paper's V=3 setting (head camera + 2 tactile hand latents, 864 tokens,
# params/model_tiny_head.yaml). With a GPU (or more cores): model_config tiny / paper and all three
# cameras in camera_node.cameras and inference_node.cameras.
camera_node:
  ros__parameters:
    cameras: [head]
    transport: auto              # subscribe Image and CompressedImage; 'raw' / 'compressed' for one
    stale_after_s: 0.5

tactile_node:
  ros__parameters:
    transport: auto
    finger_sync_tol_s: 0.016
    health.max_fill: 5
    health.max_blank_before_first: 15
    health.recover_frames: 3
    health.frozen_frames: 30
    health.stale_timeout_s: 0.5     # as the cameras; longer than ingestion may wait behind the model worker

compressor_node:
  ros__parameters:
    model_config: tiny_head
    checkpoint: models/dextacwam_tiny_head.safetensors   # the shipped model (docs/training.md); "none": seeded, untrained
    mode: on_request
    max_age_s: 0.3
    request_wait_s: 0.3           # a request waits this long for a fresh capture (ingestion catching up after a chunk)

inference_node:
  ros__parameters:
    model_config: tiny_head
    cameras: [head]
    checkpoint: models/dextacwam_tiny_head.safetensors   # the shipped model (docs/training.md); "none": seeded, untrained
    seed: 42
    num_steps: 5                  # CPU demo: 5 action steps (paper: 10) so two chunk latencies fit in one 1.8 s chunk on 2 cores; the world-model pass is once per chunk either way
    noise_scale: 0.0              # deterministic chunks from the prior mean: the shipped CPU model, sampled at noise 1, leaves per-step noise the executor clamps (docs/benchmarks.md, "Demo"); 1.0 samples the flow as the paper
    action_clip: 1.5              # normalised actions beyond +-1.5 (outside the data range) are clipped, counted
    mode: async
    sync_tol_s: 0.034
    max_obs_age_s: 0.8            # the observation's age when inference starts (includes tactile compression)
    scheduler.margin_steps: 4
    scheduler.percentile: 90.0    # start the next inference from the p90 of the recent obs->chunk latencies + margin_steps
    scheduler.cold_start_latency_s: 1.0
    scheduler.min_replan_period_s: 0.3

executor_node:
  ros__parameters:
    blend_steps: 20               # 0.67 s: consecutive chunks of the CPU model disagree by up to ~0.3 m (docs/executor.md §5)
    max_chunk_age_s: 1.5          # tiny model on a 2-core CPU: obs->chunk is ~0.6-1.2 s; lower it on a GPU host
    max_trans_m_per_tick: 0.02
    max_rot_rad_per_tick: 0.1
    max_hand_rad_per_tick: 0.15
    max_rel_trans_m: 0.5
    error_after_s: 0.2
    latency_matching: true

monitor_node:
  ros__parameters:
    record_bag: ""
    report_file: ""
