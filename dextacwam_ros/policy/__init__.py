"""The model side of the stack, ROS-free: what the compressor and inference nodes run.

- `loading`: which model a node runs (ModelSource) and loading only the parts it needs
- `tactile`: the compressor process's model (adapter + VAE encoder + compressor) and its memory rule
- `capture`: which tactile capture a compressor request is answered with
- `observation`: the inference node's buffered streams -> one observation at the latents' stamp
- `gate`: when the inference node asks for latents (in flight, timeouts, the synchronous baseline)
- `chunk_policy`: ChunkPolicy.infer(observation) -> chunk (state, encoding, model, clip, denormalise)
- `prediction`: optional predicted fingertip images (world-model rollout + VAE decode, own thread)
- `server`: the inference node's logic between its topics (load, gate, assemble, infer, account)
"""
