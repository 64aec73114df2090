# DexTacWAM, paper scale: LTX-Video 2B transformer (28 layers, 32 heads x 64), ~161M action expert
# (16 heads x 32, one block per DiT block), the full LTX-Video VAE (0.9.0 layout), authors' compressor.
name: paper
layout: null
latent_channels: 128
memory_frames: 4
video_chunk_frames: 9
num_visual_views: 3
tactile_mode: compressed
tactile_adapter: shared       # gray->RGB: one Conv2d(1->3, k=1) for all fingers (authors), or per_finger
vae:
  path: null              # point at a local LTX-Video VAE (diffusers dir or .safetensors) for real weights
  seed: 0
  block_out_channels: [128, 256, 512, 512]
  layers_per_block: [4, 3, 3, 3, 4]
  spatio_temporal_scaling: [true, true, true, false]
  patch_size: 4
  patch_size_t: 1
  scaling_factor: 1.0
compressor:               # the authors' stage-1 encoder (v0d_full)
  variant: full
  heads: 8
  set_layers: 3
  ffn_dim: 1024
  dropout: 0.0
  pose_hidden: null       # null -> latent_channels (authors: 128)
  st_blocks: 2
  st_heads: 8
  st_ffn_dim: 512
  flow_decoder_channels: 64  # stage-1 LTX-style flow heads (authors)
  flow_channels: 3        # dx, dy, divergence
  flow_pre_head: true     # per-finger pre-fusion head (stage-1 checkpoints carry it)
dit:
  num_layers: 28
  heads: 32
  head_dim: 64
  caption_channels: 4096  # T5-XXL caption width; task embeddings are precomputed or learned
  text_tokens: 64
  num_tasks: 8
  task_source: text   # T5-XXL caption embeddings, precomputed
  max_views: 5             # upstream max_view: 3 cameras + 2 tactile hands
  cross_view_every: 3
  tactile_future_input: noise
action:
  heads: 16
  head_dim: 32            # attention width 512
  ffn_mult: 4
  kv_norm: true
  kv_norm_eps: 1.0e-6
loss:
  lambda_v: 1.0
  lambda_tau: 1.0
  cond_noise: 0.1
inference:
  num_steps: 10
  sigma_shift: 1.0
  seed: 42
