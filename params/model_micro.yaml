# DexTacWAM, micro scale: the paper's structure with minimal widths, for fast unit tests (training
# sanity checks). Not meant to be deployed.
name: micro
layout: null
latent_channels: 128
memory_frames: 4
video_chunk_frames: 9
num_visual_views: 1
tactile_mode: compressed
tactile_adapter: shared       # gray->RGB: one Conv2d(1->3, k=1) for all fingers (authors), or per_finger
vae:
  path: null
  seed: 0
  block_out_channels: [8, 8, 8, 8]
  layers_per_block: [1, 1, 1, 1, 1]
  spatio_temporal_scaling: [true, true, true, false]
  patch_size: 4
  patch_size_t: 1
  scaling_factor: 1.0
compressor:               # authors' compressor structure with minimal widths
  variant: full
  heads: 8
  set_layers: 1
  ffn_dim: 128
  dropout: 0.0
  pose_hidden: 32
  st_blocks: 1
  st_heads: 8
  st_ffn_dim: 128
  flow_decoder_channels: 16  # stage-1 flow heads (authors: 64)
  flow_channels: 3
  flow_pre_head: true
dit:
  num_layers: 2
  heads: 2
  head_dim: 64            # width 128 = latent channels (a narrower proj_out could not span the velocity)
  caption_channels: 16
  text_tokens: 2
  num_tasks: 2
  task_source: learned
  max_views: null
  cross_view_every: 3
  tactile_future_input: noise
action:
  heads: 8
  head_dim: 32            # width 256 >= the 226 action channels
  ffn_mult: 1
  kv_norm: true
  kv_norm_eps: 1.0e-6
loss:
  lambda_v: 1.0
  lambda_tau: 1.0
  cond_noise: 0.1
inference:
  num_steps: 4
  sigma_shift: 1.0
  seed: 42
