"""Single-pass chunk prediction: one DiT pass, cached per-layer K/V, Euler flow-matching action steps."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from dextacwam_ros.model.action_expert import KVCache
from dextacwam_ros.model.dextacwam import DexTacWAM
from dextacwam_ros.model.observation import Observation


def flow_sigmas(num_steps: int, shift: float = 1.0) -> torch.Tensor:
    """Flow-match Euler schedule: linspace(1, 1/N, N), shifted s*x/(1+(s-1)*x), then a final 0."""
    x = torch.linspace(1.0, 1.0 / num_steps, num_steps, dtype=torch.float64)
    x = shift * x / (1 + (shift - 1) * x)
    return torch.cat([x, torch.zeros(1, dtype=torch.float64)])


@dataclass
class ChunkResult:
    """One predicted action chunk (normalised, model space) and where the time went."""

    actions: np.ndarray  # float32 [chunk, action_dim]
    timings_ms: dict[str, float] = field(default_factory=dict)  # world_model, action_steps, total
    seed: int = 0
    num_steps: int = 0


class ChunkPredictor:
    """predict(obs): DiT once at the first denoising step, then num_steps action steps on the cache alone."""

    def __init__(
        self,
        model: DexTacWAM,
        num_steps: int | None = None,
        seed: int | None = None,
        sigma_shift: float | None = None,
        noise_scale: float | None = None,
    ) -> None:
        """noise_scale multiplies the initial action noise: 1 samples the learned flow (paper); below 1 is a
        lower sampling temperature, 0 integrates the ODE from the prior's mean (a deterministic chunk)."""
        inf = model.cfg.inference
        self.model = model
        self.cfg = model.cfg
        self.num_steps = int(num_steps if num_steps is not None else inf.num_steps)
        self.seed = int(seed if seed is not None else inf.seed)
        self.sigmas = flow_sigmas(self.num_steps, float(sigma_shift if sigma_shift is not None else inf.sigma_shift))
        self.noise_scale = float(noise_scale if noise_scale is not None else inf.noise_scale)
        if not 0.0 <= self.noise_scale <= 1.0:
            raise ValueError(f"noise_scale={self.noise_scale!r}; expected 0 .. 1")

    def _sync(self) -> None:
        if self.model.device.type == "cuda":
            torch.cuda.synchronize(self.model.device)

    def _inputs(
        self, obs: Observation, seed: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Validated observation -> (clean latents, future noise, action noise, state, text) on the model device."""
        cfg, m = self.cfg, self.model
        o = obs.validated(cfg)
        dev, dt = m.device, m.dtype
        h, w = cfg.latent_hw
        gen = torch.Generator(device="cpu").manual_seed(seed)  # CPU noise: same chunk on every device
        fut = torch.randn(1, cfg.num_views, cfg.latent_channels, cfg.t_future, h, w, generator=gen)
        act = torch.randn(1, cfg.action_chunk, cfg.action_dim, generator=gen) * self.noise_scale
        clean = m.observation_latents(o.visual.to(dev, dt)[None], o.tactile.to(dev, dt)[None])
        # The action sample x is integrated in float32 whatever the compute dtype.
        return clean, fut.to(dev, dt), act.to(dev), o.state.to(dev, dt)[None], m.task_tokens(o.task)

    def _world_model_cache(self, clean: torch.Tensor, fut: torch.Tensor, text: torch.Tensor) -> KVCache:
        """The one DiT pass (futures at sigma 1) -> every action block's cross-attention K/V."""
        m = self.model
        latents, ts = m.noised_latents(clean, fut, 1.0)
        _, hidden = m.world_model(latents, ts, text)
        n_visual = self.cfg.num_visual_views * self.cfg.tokens_per_view
        return m.action_expert.build_cache(hidden, n_visual)

    def _euler(self, x: torch.Tensor, state: torch.Tensor, cache: KVCache, i: int) -> torch.Tensor:
        """One flow-matching Euler step x <- x + (sigma_{i+1} - sigma_i) * v(x, sigma_i); x stays float32."""
        s, s_next = float(self.sigmas[i]), float(self.sigmas[i + 1])
        sigma = torch.full((x.shape[0],), s, device=x.device, dtype=torch.float32)
        v = self.model.action_expert(x.to(state.dtype), sigma, state, cache)
        return x + (s_next - s) * v.float()

    @torch.no_grad()
    def predict(self, obs: Observation, seed: int | None = None) -> ChunkResult:
        """Cached prediction: world model once, then every action step on its per-layer K/V cache."""
        seed = self.seed if seed is None else int(seed)
        t0 = time.perf_counter()
        clean, fut, x, state, text = self._inputs(obs, seed)
        cache = self._world_model_cache(clean, fut, text)
        self._sync()
        t1 = time.perf_counter()
        for i in range(self.num_steps):
            x = self._euler(x, state, cache, i)
        self._sync()
        t2 = time.perf_counter()
        actions = x[0].float().cpu().numpy().astype(np.float32)
        timings = {"world_model": (t1 - t0) * 1e3, "action_steps": (t2 - t1) * 1e3, "total": (t2 - t0) * 1e3}
        return ChunkResult(actions=actions, timings_ms=timings, seed=seed, num_steps=self.num_steps)

    @torch.no_grad()
    def predict_uncached(self, obs: Observation, seed: int | None = None) -> ChunkResult:
        """Reference: recompute the full world model (same inputs, same noise) at every denoising step."""
        seed = self.seed if seed is None else int(seed)
        t0 = time.perf_counter()
        clean, fut, x, state, text = self._inputs(obs, seed)
        for i in range(self.num_steps):
            cache = self._world_model_cache(clean, fut, text)
            x = self._euler(x, state, cache, i)
        self._sync()
        t1 = time.perf_counter()
        actions = x[0].float().cpu().numpy().astype(np.float32)
        return ChunkResult(actions=actions, timings_ms={"total": (t1 - t0) * 1e3}, seed=seed, num_steps=self.num_steps)
