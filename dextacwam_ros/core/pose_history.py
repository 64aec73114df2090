"""Measured EE pose history, interpolated at a past time (the chunk anchor and the model state)."""

from __future__ import annotations

import bisect

import numpy as np
from numpy.typing import NDArray

from dextacwam_ros.core import se3
from dextacwam_ros.core.errors import InputError, PoseUnavailable
from dextacwam_ros.core.stamp_order import StampOrder, Verdict

Array = NDArray[np.float64]


class PoseHistory:
    """Time-ordered T_base_ee samples of one arm over the last max_age_ns.

    Stamps must increase: duplicates and small backward steps are rejected and counted; a jump
    backwards >= restart_jump_ns (bag restart) clears the history and is counted as a restart.
    """

    def __init__(self, max_age_ns: int = 2_000_000_000, restart_jump_ns: int = 1_000_000_000, se3_tol: float = 1e-3) -> None:
        if int(max_age_ns) <= 0:
            raise InputError(f"PoseHistory: max_age_ns must be > 0, got {max_age_ns}")
        self.max_age_ns = int(max_age_ns)
        self.se3_tol = float(se3_tol)
        self._order = StampOrder(restart_jump_ns)
        self._t: list[int] = []
        self._T: list[Array] = []
        self.invalid = 0

    @property
    def counts(self) -> dict[str, int]:
        """ok / duplicate / out_of_order / restart / invalid sample counts."""
        return {**self._order.counts, "invalid": self.invalid}

    def __len__(self) -> int:
        return len(self._t)

    def add(self, t_ns: int, T_base_ee: Array) -> Verdict:
        """Add a sample; return the stamp verdict. Raises InputError (counted) for a non-SE(3) pose."""
        T = np.asarray(T_base_ee, dtype=np.float64)
        if T.shape != (4, 4):
            self.invalid += 1
            raise InputError(f"PoseHistory.add: T_base_ee must be 4x4, got shape {T.shape}")
        err = se3.se3_error(T)
        if not err <= self.se3_tol:
            self.invalid += 1
            raise InputError(f"PoseHistory.add: T_base_ee is not a valid SE(3) pose (error {err:.2e} > {self.se3_tol:g})")
        verdict = self._order.check(int(t_ns))
        if verdict == "restart":
            self._t.clear()
            self._T.clear()
        if verdict in ("ok", "restart"):
            self._t.append(int(t_ns))
            self._T.append(T.copy())
            self._prune()
        return verdict

    def _prune(self) -> None:
        cutoff = self._t[-1] - self.max_age_ns
        n = bisect.bisect_left(self._t, cutoff)
        # keep one sample at or before the cutoff so times just inside the window stay interpolable
        n = max(0, n - 1)
        if n:
            del self._t[:n]
            del self._T[:n]

    def latest(self) -> tuple[int, Array]:
        """(t_ns, T) of the newest sample, or PoseUnavailable(NO_DATA)."""
        if not self._t:
            raise PoseUnavailable("NO_DATA", "no pose received yet")
        return self._t[-1], self._T[-1].copy()

    def span_ns(self) -> tuple[int, int]:
        if not self._t:
            raise PoseUnavailable("NO_DATA", "no pose received yet")
        return self._t[0], self._t[-1]

    def at(self, t_ns: int, max_gap_ns: int, edge_tol_ns: int = 0) -> Array:
        """T_base_ee at t_ns: interpolated (lerp + slerp) between the bracketing samples.

        Raises PoseUnavailable: NO_DATA, GAP_TOO_LARGE (bracketing samples more than max_gap_ns
        apart) or OUTSIDE_RANGE (t before the oldest or after the newest sample by more than
        edge_tol_ns; within edge_tol_ns the edge sample is returned, never extrapolated).
        """
        t = int(t_ns)
        if not self._t:
            raise PoseUnavailable("NO_DATA", "no pose received yet")
        t_old, t_new = self._t[0], self._t[-1]
        if t > t_new:
            if t - t_new <= edge_tol_ns:
                return self._T[-1].copy()
            raise PoseUnavailable("OUTSIDE_RANGE", f"t is {(t - t_new) / 1e6:.1f} ms after the newest pose")
        if t < t_old:
            if t_old - t <= edge_tol_ns:
                return self._T[0].copy()
            raise PoseUnavailable("OUTSIDE_RANGE", f"t is {(t_old - t) / 1e6:.1f} ms before the oldest pose")
        i = bisect.bisect_left(self._t, t)
        if self._t[i] == t:
            return self._T[i].copy()
        ta, tb = self._t[i - 1], self._t[i]
        if tb - ta > max_gap_ns:
            gap_ms, max_ms = (tb - ta) / 1e6, max_gap_ns / 1e6
            raise PoseUnavailable("GAP_TOO_LARGE", f"poses around t are {gap_ms:.1f} ms apart (max {max_ms:.1f} ms)")
        alpha = (t - ta) / (tb - ta)
        return se3.interpolate(self._T[i - 1], self._T[i], alpha)
