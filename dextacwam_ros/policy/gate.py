"""When the inference node asks the compressor for latents (ROS-free).

One inference at a time: while one runs, or while a request is in flight, nothing new is asked. A
request unanswered for latent_timeout_s is dropped (counted, refused as STALE; the refusal also names each
camera whose newest frame is missing or older than max_obs_age_s) and the next decision is made afresh.
What is due: `async` asks when the scheduler says so (early enough, from the measured latency, that the
new chunk lands before the current one runs out); `synchronous` is the authors' client, the baseline:
infer, play the whole chunk, then infer again.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from dextacwam_ros.core.params import param
from dextacwam_ros.core.scheduler import InferenceScheduler
from dextacwam_ros.layout import Layout


@dataclass
class GateParams:
    """inference_node: when to ask for latents."""

    mode: str = param("async", "'async' (start early, from measured latency) or 'synchronous' (infer, then play "
                      "the whole chunk: the authors' client)", choices=("async", "synchronous"))
    latent_timeout_s: float = param(1.0, "a latent request unanswered this long is dropped and retried")


class RequestGate:
    """decide(now) -> "request" (publish one now), "timeout" (the pending one was dropped) or None."""

    def __init__(self, layout: Layout, scheduler: InferenceScheduler, params: GateParams) -> None:
        self.layout = layout
        self.scheduler = scheduler
        self.p = params
        self._lock = threading.Lock()
        self.pending_ns: int | None = None   # when the request in flight was sent
        self.busy = False                    # an inference is running
        self.chunk_t0: int | None = None     # the current chunk's observation time
        self.chunk_pub_ns: int | None = None
        self.request_ns: int | None = None   # the request being answered (pending or running), for lock-step

    def decide(self, now_ns: int) -> str | None:
        with self._lock:
            if self.busy:
                return None  # the next request is decided when the inference is done
            if self.pending_ns is not None:
                if now_ns - self.pending_ns > self.p.latent_timeout_s * 1e9:
                    self.pending_ns = self.request_ns = None
                    return "timeout"
                return None
            if self.p.mode == "synchronous":
                end = None if self.chunk_pub_ns is None else self.chunk_pub_ns + self.layout.chunk_len * self.layout.period_ns
                due = end is None or now_ns >= end
            else:
                due = self.scheduler.should_start(now_ns, self.chunk_t0, busy=False)
            if due:
                self.pending_ns = self.request_ns = int(now_ns)
                return "request"
            return None

    def in_flight(self) -> int | None:
        """The time of the request being answered (its latents awaited or its inference running), else None."""
        with self._lock:
            return self.request_ns

    def abandon(self) -> bool:
        """Drop a pending request whose latents never came (lock-step, where simulated time stands still while
        it waits, so the latent timeout cannot pass); False if none was pending."""
        with self._lock:
            if self.pending_ns is None:
                return False
            self.pending_ns = self.request_ns = None
            return True

    def pending(self) -> int | None:
        with self._lock:
            return self.pending_ns

    def start(self) -> None:
        """The pending request was answered with an observation: the inference runs now."""
        with self._lock:
            self.pending_ns, self.busy = None, True

    def refused(self) -> None:
        """The pending request's observation was refused: ask again at the next decision."""
        with self._lock:
            self.pending_ns = self.request_ns = None

    def finished(self, chunk_t0: int | None = None, pub_ns: int | None = None) -> None:
        """The inference ended (with its chunk published at pub_ns, or without a chunk)."""
        with self._lock:
            self.busy = False
            if self.pending_ns is None:  # (serve() calls this twice: a request made in between stays in flight)
                self.request_ns = None
            if chunk_t0 is not None:
                self.chunk_t0, self.chunk_pub_ns = int(chunk_t0), pub_ns
