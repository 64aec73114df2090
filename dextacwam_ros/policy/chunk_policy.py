"""ChunkPolicy.infer(observation) -> chunk: everything between an assembled observation and a chunk.

The state (joint groups + EE poses at t_obs) becomes the action expert's state token; the cameras are
VAE-encoded into the deployment memory window (core.memory, the rule the compressor applies to the
tactile encodings); the chunk predictor runs one world-model pass and the cached action steps; the
normalised actions are clipped to +-action_clip (counted), denormalised and decoded into a Chunk
(relative EE poses, hand targets, forces). With switch_policy rtc the action steps are guided towards
the previous chunk's still-to-execute prefix (core.rtc.PrefixGuide, model.rtc_sampler.rtc_predict),
with the delay d from the measured latency the caller passes. A vision-only model (tactile_mode "none")
takes observations without tactile latents (RawObservation.latents None); one given latents refuses them.
ROS-free; the inference node only wires it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dextacwam_ros.core.chunk import Chunk, chunk_from_action
from dextacwam_ros.core.memory import MemoryWindow
from dextacwam_ros.core.norm_table import load_norm_table
from dextacwam_ros.core.params import param
from dextacwam_ros.core.preprocess import joints_by_group, state_token_row, state_vector
from dextacwam_ros.core.rtc import PrefixGuide, RTCParamError, RTCParams, SwitchParams, SwitchPolicy, mix_leftover
from dextacwam_ros.layout import Layout, params_dir, resolve_package_file
from dextacwam_ros.policy.loading import ModelSource, load_world_action_model
from dextacwam_ros.policy.observation import RawObservation


@dataclass
class PolicyParams:
    """inference_node: the chunk predictor and its output."""

    seed: int = param(42, "noise seed of the chunk predictor (fixed: same input -> same chunk)")
    num_steps: int = param(5, "action denoising steps (Euler flow matching). CPU demo: 5 so two chunk latencies fit "
                           "in one 1.8 s chunk on 2 cores (paper: 10; the world-model pass runs once per chunk either way)")
    noise_scale: float = param(0.0, "initial action noise scale: 0 integrates from the prior mean (deterministic chunks; "
                               "the shipped CPU model sampled at 1 leaves per-step noise the executor clamps), "
                               "1 samples the flow as the paper")
    action_clip: float = param(1.5, "clip normalised actions to +-this before denormalising (1 = the training data's "
                               "1st..99th percentile; 0: off); clipped values are counted")
    task_id: int = param(0, "task index for the task embedding")
    task_embedding: str = param("", "safetensors file with a precomputed text embedding 'text' [L, caption_channels] "
                                "(configs with dit.task_source: text, e.g. paper); overrides task_id")
    warmup_runs: int = param(2, "predictions run at start-up before reporting ready")

    def check(self) -> None:
        from dextacwam_ros.core.errors import ParamError

        if self.num_steps < 1 or self.warmup_runs < 0 or self.action_clip < 0 or not 0 <= self.noise_scale <= 1:
            raise ParamError(f"PolicyParams: need num_steps >= 1, warmup_runs >= 0, action_clip >= 0, "
                             f"0 <= noise_scale <= 1; got {self}")


@dataclass
class RTCInfo:
    """How one chunk was guided (switch_policy rtc)."""

    guided: bool
    reason: str                 # PrefixGuide.last_reason: guided, no_previous, restart, no_leftover
    s: int = 0                  # steps between the previous chunk's origin and this one's
    d: int = 0                  # delay steps frozen to the previous chunk (after clipping)
    d_raw: int = 0              # ceil(measured delay / period) before clipping
    prefix_err_rms: float = float("nan")  # weighted prefix error, normalised units


@dataclass
class PolicyOutput:
    chunk: Chunk
    n_clipped: int                                   # normalised action values clipped
    compute_ms: float                                # encode + world model + action steps
    timings_ms: dict[str, float] = field(default_factory=dict)  # visual_encode, world_model, action_steps
    rtc: RTCInfo | None = None                       # switch_policy rtc only
    model_obs: Any = None                            # the model Observation the chunk came from (predict_chunk's)


class ChunkPolicy:
    """The world-action model behind one narrow call: infer(RawObservation) -> PolicyOutput."""

    def __init__(self, layout: Layout, params: PolicyParams, src: ModelSource, cameras: list[str],
                 switch: SwitchParams | None = None, rtc: RTCParams | None = None, keep_decoder: bool = False) -> None:
        """keep_decoder: also load the VAE decoder (decoding world-model rollouts, policy.prediction)."""
        from dextacwam_ros.model import ChunkPredictor, NormStats

        self.layout = layout
        self.p = params
        self.switch = (switch or SwitchParams()).policy
        self.rtc_params = rtc or RTCParams()
        self.cameras = list(cameras)
        self.model, stats, source = load_world_action_model(src, keep_decoder=keep_decoder)
        self.cfg = self.model.cfg
        self.predictor = ChunkPredictor(self.model, num_steps=params.num_steps, seed=params.seed,
                                        noise_scale=params.noise_scale)
        if stats is not None:
            self.stats, stats_src = stats, "checkpoint"
        else:
            t = load_norm_table(src.norm_stats or params_dir() / "norm_stats_default.yaml", layout)
            self.stats = NormStats(t.state_q01, t.state_q99, t.action_q01, t.action_q99)
            stats_src = str(src.norm_stats or "norm_stats_default.yaml")
        self.task = load_task(params.task_embedding, params.task_id)
        self.source = f"{source}; normalisation stats from {stats_src}"
        self.memory = MemoryWindow(slots=self.cfg.memory_frames, spacing_ns=layout.chunk_len * layout.period_ns)
        self.guide = PrefixGuide(layout, self.rtc_params, self.stats.normalize_chunk, target_clip=self.p.action_clip)
        self.chunks = 0

    @property
    def has_tactile(self) -> bool:
        """False for a vision-only model (tactile_mode "none"): observations carry no tactile latents."""
        return bool(self.cfg.has_tactile)

    def warm_up(self, stop: Any = None) -> list[float]:
        """warmup_runs predictions on blank inputs (the first calls allocate); their times in ms."""
        import torch

        from dextacwam_ros.model import Observation

        h, w = self.layout.image_hw
        frames = torch.zeros(len(self.cameras), h, w, 3, dtype=torch.uint8)
        c, t_lat, (lh, lw) = self.cfg.latent_channels, self.cfg.t_lat, self.cfg.latent_hw
        times = []
        for _ in range(max(1, self.p.warmup_runs)):
            if stop is not None and stop.is_set():
                break
            t0 = time.perf_counter()
            z = self.model.encode_visual(frames)
            obs = Observation(visual=z.repeat(1, 1, self.cfg.memory_frames, 1, 1),
                              tactile=torch.zeros(self.cfg.num_tactile_views, c, t_lat, lh, lw) if self.has_tactile else None,
                              state=torch.zeros(self.layout.action.width), task=self.task)
            self.predictor.predict(obs)
            times.append((time.perf_counter() - t0) * 1e3)
        return times

    def state_token(self, obs: RawObservation) -> np.ndarray:
        """The action expert's normalised state token for the observation."""
        lay = self.layout
        groups = joints_by_group(lay.all_joint_names, obs.q, lay)
        s_raw = state_vector(groups, obs.T[lay.hands[0]], obs.T[lay.hands[1]], lay)
        return self.stats.normalize_action(state_token_row(s_raw, lay))

    def clip(self, a: np.ndarray) -> tuple[np.ndarray, int]:
        """Normalised actions clipped to +-action_clip (0: off), and how many values were clipped."""
        lim = self.p.action_clip
        if lim <= 0:
            return a, 0
        n = int(np.count_nonzero(np.abs(a) > lim))
        return (np.clip(a, -lim, lim) if n else a), n

    def infer(self, obs: RawObservation, now_ns: int, delay_s: float | None = None) -> PolicyOutput:
        """One chunk for the observation; raises ChunkRejected if the model's output is not a valid chunk.
        delay_s: the measured obs -> chunk latency quantile (the scheduler's), needed with switch_policy rtc."""
        import torch

        from dextacwam_ros.model import Observation

        t0 = time.perf_counter()
        s = self.state_token(obs)
        with torch.inference_mode():
            z_now = self.model.encode_visual(torch.from_numpy(np.stack(obs.frames)))  # [V, C, 1, h, w]
            visual = torch.cat(list(self.memory.update(obs.t_obs, z_now)), dim=2)
        t_enc = time.perf_counter()
        tactile = None if obs.latents is None else torch.from_numpy(obs.latents).float()  # None: vision-only
        model_obs = Observation(visual=visual.clone(), tactile=tactile,
                                state=torch.from_numpy(s).float(), task=self.task)  # clone: a normal tensor for autograd
        anchors = np.stack([obs.T[h] for h in self.layout.hands])
        out = self.predict_chunk(model_obs, obs.t_obs, anchors, now_ns, delay_s)
        out.compute_ms = (time.perf_counter() - t0) * 1e3
        out.timings_ms["visual_encode"] = (t_enc - t0) * 1e3
        return out

    def predict_chunk(self, model_obs: Any, t_obs_ns: int, anchors: np.ndarray, now_ns: int,
                      delay_s: float | None = None) -> PolicyOutput:
        """The chunk for an assembled model Observation at t_obs_ns with per-hand anchors [n_hands, 4, 4] (the
        measured EE poses at t_obs, layout order): plain, or guided with switch_policy rtc."""
        t0 = time.perf_counter()
        info = None
        if self.switch is SwitchPolicy.RTC:
            if delay_s is None:
                raise RTCParamError("switch_policy rtc: predict_chunk needs delay_s, the measured obs -> chunk latency")
            g = self.guide.guidance(t_obs_ns, anchors, delay_s)
            if g is None:
                info = RTCInfo(False, self.guide.last_reason)
                res = self.predictor.predict(model_obs)
            else:
                from dextacwam_ros.model.rtc_sampler import rtc_predict

                res = rtc_predict(self.predictor, model_obs, g.target, g.weights, self.rtc_params.beta,
                                  method=self.rtc_params.method)
                info = RTCInfo(True, "guided", g.s, g.delay.steps, g.delay.raw, res.prefix_err_rms)
        else:
            res = self.predictor.predict(model_obs)
        a, n_clip = self.clip(res.actions)
        raw = self.stats.denormalize_chunk(a)
        if info is not None and info.guided and self.rtc_params.method == "inpaint":
            # the frozen rows become the commands the executor is playing, unclipped (docs/executor.md §14.6)
            raw = mix_leftover(raw, g.leftover, g.weights)
        self.chunks += 1
        chunk = chunk_from_action(raw, self.layout, t_obs_ns, self.chunks, now_ns)
        if self.switch is SwitchPolicy.RTC:
            self.guide.remember(raw, t_obs_ns, anchors)
        timings = {"world_model": res.timings_ms.get("world_model", float("nan")),
                   "action_steps": res.timings_ms.get("action_steps", float("nan"))}
        return PolicyOutput(chunk, n_clip, (time.perf_counter() - t0) * 1e3, timings, info, model_obs)


def load_task(path: str, task_id: int) -> Any:
    """The task conditioning: a task id, or the precomputed text embedding in a safetensors file (key 'text')."""
    if not path:
        return task_id
    from safetensors.torch import load_file

    from dextacwam_ros.model.checkpoint_meta import refuse_non_safetensors

    refuse_non_safetensors(resolve_package_file(path))
    t = load_file(str(resolve_package_file(path)))
    if "text" not in t:
        raise ValueError(f"task_embedding {path}: no tensor 'text' (have {sorted(t)})")
    return t["text"].float()
