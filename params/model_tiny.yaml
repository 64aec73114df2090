# DexTacWAM, tiny scale: the paper's structure (192x256 inputs, 128 latent channels, 6x8 grid,
# memory 4, video chunk 9 -> T_lat 6, action chunk 54) with small widths, for real time on a 2-core CPU.
# Layout facts (image size, views, fingers, action/state widths) come from params/layout.yaml.
name: tiny
layout: null
latent_channels: 128
memory_frames: 4
video_chunk_frames: 9
num_visual_views: 3
tactile_mode: compressed
tactile_adapter: shared       # gray->RGB: one Conv2d(1->3, k=1) for all fingers (authors), or per_finger
vae:                      # diffusers AutoencoderKLLTXVideo; same 32x spatial / 8x temporal compression
  path: null              # local LTX VAE dir or .safetensors; null -> built from config with `seed`
  seed: 0
  block_out_channels: [8, 16, 32, 32]
  layers_per_block: [1, 1, 1, 1, 1]
  spatio_temporal_scaling: [true, true, true, false]
  patch_size: 4
  patch_size_t: 1
  scaling_factor: 1.0
compressor:               # authors' compressor sizes (they are small already)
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
  num_layers: 4           # blocks 0 and 3 attend across views, 1 and 2 within each view
  heads: 4
  head_dim: 64            # width 256
  caption_channels: 64
  text_tokens: 4
  num_tasks: 8
  task_source: learned  # one learned token set per task id (no text encoder on the robot PC)
  max_views: null
  cross_view_every: 3
  tactile_future_input: noise
action:
  heads: 8
  head_dim: 32            # width 256 >= the 226 action channels, so proj_out spans any velocity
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
