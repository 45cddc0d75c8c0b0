"""The track table: one track per robot, Hungarian association by colour code and motion gate,
constant-velocity prediction, coasting and loss.

Every robot of the marker configuration has one track, indexed by its row in the configuration.
A marker measured by a camera carries the identity of its colour pair; it may update only the
track of that identity, and only if it lies within the track's motion gate around its
constant-velocity prediction. Each camera's markers are assigned to the tracks one-to-one: since
a marker may go only to the one track of its identity, the optimal assignment of the gated
squared distances is, for each track, the cheapest of its markers within the gate; so two
markers of the same colour pair (a robot and a look-alike) never both update a track and the
nearer one wins; a marker of one robot can never update another robot's track, so neighbours
cannot swap identities. A track not seen at a tick coasts on its prediction (its ``age`` grows, its
expected error grows) and is reported lost once it has not been seen for ``lost_after_s``; it is
never frozen silently at its last pose. A robot that reappears (or was never seen) is (re)born at
the first marker of its colour pair.

Frames and units: world frame, metres, seconds, radians.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vision.errors import VisionError
from vision.fusion import Fused, fuse
from vision.poses import wrap_angle

_BIG = 1e9
_TIME_EPS = 1e-6


@dataclass(frozen=True)
class TrackingConfig:
    """How tracks are gated, coasted and lost.

    Attributes
    ----------
    lost_after_s:
        A robot not seen for this long (s) is reported lost (default 0.2 s: two vision periods).
    gate_m:
        Motion-gate radius (m) around the constant-velocity prediction right after a sighting.
    max_speed_mps:
        Growth of the gate (m/s) with the time since the robot was last seen: covers a robot
        changing its velocity between sightings, up to a full reversal at the Khepera's 0.4 m/s.
    merge_gate_m:
        Largest distance (m) between two cameras' markers of one robot that are fused; beyond it
        the marker nearer the prediction (or, for a new track, the more accurate one) is kept.
    velocity_gain:
        Weight (0..1] of a new velocity measurement in the velocity estimate.
    coast_error_mps:
        Growth (m/s) of a coasting robot's expected position error with its age.
    """

    lost_after_s: float = 0.2
    gate_m: float = 0.02
    max_speed_mps: float = 0.8
    merge_gate_m: float = 0.03
    velocity_gain: float = 0.6
    coast_error_mps: float = 0.1

    def __post_init__(self) -> None:
        for name in ("lost_after_s", "gate_m", "max_speed_mps", "merge_gate_m"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise VisionError(f"tracking config: {name} must be positive, got {value!r}")
        if not 0 < self.velocity_gain <= 1:
            raise VisionError(
                f"tracking config: velocity_gain must lie in (0, 1], got {self.velocity_gain!r}"
            )
        if not np.isfinite(self.coast_error_mps) or self.coast_error_mps < 0:
            raise VisionError(
                f"tracking config: coast_error_mps must be >= 0, got {self.coast_error_mps!r}"
            )


@dataclass(frozen=True)
class Measurements:
    """One camera's markers in the world at one frame.

    Attributes
    ----------
    t:
        Timestamp of the frame (s, mid-exposure).
    ids:
        ``(M,) int64`` robot id of each marker's colour pair.
    xy:
        ``(M, 2)`` world positions (m).
    theta:
        ``(M,)`` headings (rad).
    error_m:
        ``(M,)`` expected 1-sigma position errors (m).
    """

    t: float
    ids: np.ndarray
    xy: np.ndarray
    theta: np.ndarray
    error_m: np.ndarray

    @classmethod
    def empty(cls, t: float) -> Measurements:
        """No marker at time ``t``."""
        return cls(t, np.empty(0, np.int64), np.empty((0, 2)), np.empty(0), np.empty(0))


@dataclass(frozen=True)
class TrackUpdate:
    """The state of every track after one tick (rows follow the configuration's robots).

    ``alive`` rows are tracked (seen now or coasting); ``lost_now`` rows were declared lost at
    this tick; ``lost`` rows are lost (and had been tracked before).
    """

    t: float
    alive: np.ndarray
    seen: np.ndarray
    xy: np.ndarray
    theta: np.ndarray
    age: np.ndarray
    error_m: np.ndarray
    cameras: np.ndarray
    lost: np.ndarray
    lost_now: np.ndarray
    fused: Fused


class TrackTable:
    """The tracks of the configured robots (see the module docstring).

    Parameters
    ----------
    robot_ids:
        The robot ids of the marker configuration, distinct.
    config:
        Gating, coasting and loss settings.
    """

    def __init__(self, robot_ids: Sequence[int], config: TrackingConfig | None = None) -> None:
        ids = np.asarray(robot_ids, dtype=np.int64).reshape(-1)
        if np.unique(ids).size != ids.size:
            raise VisionError("tracking: robot ids must be distinct")
        self.config = config if config is not None else TrackingConfig()
        self.ids = ids
        self._id_order = np.argsort(ids, kind="stable")
        self._sorted_ids = ids[self._id_order]
        n = ids.size
        self.alive = np.zeros(n, dtype=bool)
        self.ever = np.zeros(n, dtype=bool)
        self.xy = np.zeros((n, 2))
        self.v = np.zeros((n, 2))
        self.v_known = np.zeros(n, dtype=bool)
        self.theta = np.zeros(n)
        self.omega = np.zeros(n)
        self.t_seen = np.zeros(n)
        self.cameras_last = np.zeros(n, dtype=np.uint8)
        self.err_seen = np.zeros(n)
        self.t_last: float | None = None

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Constant-velocity predictions ``(xy (R, 2), theta (R,))`` of every track at time ``t``."""
        dt = (t - self.t_seen)[:, None]
        return self.xy + self.v * dt, wrap_angle(self.theta + self.omega * dt[:, 0])

    def gate_radius(self, t: float) -> np.ndarray:
        """``(R,)`` motion-gate radii (m) at time ``t``."""
        age = np.maximum(t - self.t_seen, 0.0)
        return self.config.gate_m + self.config.max_speed_mps * age

    def _assign(self, meas: Measurements, t: float, pred: np.ndarray) -> tuple[np.ndarray, ...]:
        """Assign one camera's markers to tracks; returns ``(rows, cols)`` of the accepted pairs.

        A marker's only candidate is the track of its identity: within the gate around that
        track's prediction, its cost is the squared distance over the squared gate; a track being
        (re)born takes the most accurate marker of its colour pair. Each track takes its cheapest
        candidate (the first of equals), which is the optimal one-to-one assignment.
        """
        m = meas.ids.size
        n = self.ids.size
        if m == 0 or n == 0:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        pos = np.minimum(np.searchsorted(self._sorted_ids, meas.ids), n - 1)
        row = self._id_order[pos]
        known = self.ids[row] == meas.ids
        d2 = np.square(pred[row] - meas.xy).sum(axis=1)
        gate2 = np.square(self.gate_radius(t)[row])
        alive = self.alive[row]
        take = known & (~alive | (d2 <= gate2))
        cost = np.where(alive, d2 / gate2, 1.0 + meas.error_m)
        cand = np.flatnonzero(take)
        if cand.size == 0:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        order = cand[np.lexsort((cand, cost[cand], row[cand]))]  # by track, then cost, then marker
        first = np.ones(order.size, dtype=bool)
        first[1:] = row[order[1:]] != row[order[:-1]]
        cols = order[first]
        return row[cols], cols

    def step(self, t: float, per_camera: Sequence[Measurements]) -> TrackUpdate:
        """Update the tracks with the cameras' markers of one tick.

        Parameters
        ----------
        t:
            Time of the tick (s); markers measured at other times are moved to it along their
            track's velocity.
        per_camera:
            One :class:`Measurements` per camera (empty for a camera without a frame).

        Returns
        -------
        The :class:`TrackUpdate` of this tick.
        """
        if self.t_last is not None and t < self.t_last - _TIME_EPS:
            raise VisionError(f"tracking: time went backwards ({t} s after {self.t_last} s)")
        n, n_cam = self.ids.size, len(per_camera)
        pred_xy, pred_th = self.predict(t)
        mxy = np.zeros((n_cam, n, 2))
        mth = np.zeros((n_cam, n))
        merr = np.ones((n_cam, n))
        mseen = np.zeros((n_cam, n), dtype=bool)
        for c, meas in enumerate(per_camera):
            rows, cols = self._assign(meas, t, pred_xy)
            shift = (t - meas.t) * np.where(self.alive[rows, None], self.v[rows], 0.0)
            mxy[c, rows] = meas.xy[cols] + shift
            mth[c, rows] = meas.theta[cols]
            merr[c, rows] = meas.error_m[cols]
            mseen[c, rows] = True
        if n_cam >= 2:
            self._resolve_conflicts(mxy, merr, mseen, pred_xy)
        fused = fuse(mxy, mth, merr, mseen)
        return self._update(t, fused, pred_xy, pred_th)

    def _resolve_conflicts(
        self, mxy: np.ndarray, merr: np.ndarray, mseen: np.ndarray, pred_xy: np.ndarray
    ) -> None:
        """Where cameras disagree beyond the merge gate, keep only the most plausible marker."""
        multi = mseen.sum(axis=0) >= 2
        if not multi.any():
            return
        spread = np.zeros(mseen.shape[1])
        for a in range(mseen.shape[0]):
            for b in range(a + 1, mseen.shape[0]):
                both = mseen[a] & mseen[b]
                d = np.hypot(mxy[a, :, 0] - mxy[b, :, 0], mxy[a, :, 1] - mxy[b, :, 1])
                spread = np.where(both, np.maximum(spread, d), spread)
        bad = multi & (spread > self.config.merge_gate_m)
        if not bad.any():
            return
        dist = np.hypot(mxy[..., 0] - pred_xy[None, :, 0], mxy[..., 1] - pred_xy[None, :, 1])
        score = np.where(self.alive[None, :], dist, merr)
        score = np.where(mseen, score, np.inf)
        best = np.argmin(score, axis=0)
        keep = np.arange(mseen.shape[0])[:, None] == best[None, :]
        mseen &= np.where(bad[None, :], keep, True)

    def _update(
        self, t: float, fused: Fused, pred_xy: np.ndarray, pred_th: np.ndarray
    ) -> TrackUpdate:
        cfg = self.config
        seen = fused.seen
        was_alive = self.alive.copy()
        # Velocity from consecutive sightings of tracks that stay alive.
        upd = seen & was_alive
        dt = t - self.t_seen
        if upd.any():
            dtu = np.maximum(dt[upd], _TIME_EPS)
            v_meas = (fused.xy[upd] - self.xy[upd]) / dtu[:, None]
            w_meas = wrap_angle(fused.theta[upd] - self.theta[upd]) / dtu
            # The first velocity of a track is taken as measured, later ones are smoothed.
            g = np.where(self.v_known[upd], cfg.velocity_gain, 1.0)
            self.v[upd] = g[:, None] * v_meas + (1 - g[:, None]) * self.v[upd]
            self.omega[upd] = g * w_meas + (1 - g) * self.omega[upd]
            self.v_known[upd] = True
        born = seen & ~was_alive
        self.v[born] = 0.0
        self.omega[born] = 0.0
        self.v_known[born] = False
        self.xy[seen] = fused.xy[seen]
        self.theta[seen] = fused.theta[seen]
        self.t_seen[seen] = t
        self.err_seen[seen] = fused.error_m[seen]
        self.alive |= seen
        self.ever |= seen
        age = np.where(self.alive, t - self.t_seen, 0.0)
        lost_now = self.alive & ~seen & (age >= cfg.lost_after_s - _TIME_EPS)
        self.alive &= ~lost_now
        self.v[lost_now] = 0.0
        self.omega[lost_now] = 0.0
        self.t_last = t
        self.cameras_last = fused.cameras.copy()
        xy = np.where(seen[:, None], fused.xy, pred_xy)
        theta = np.where(seen, fused.theta, pred_th)
        error = self.err_seen + cfg.coast_error_mps * age
        return TrackUpdate(
            t=t,
            alive=self.alive.copy(),
            seen=seen.copy(),
            xy=xy,
            theta=wrap_angle(theta),
            age=age,
            error_m=error,
            cameras=fused.cameras,
            lost=self.ever & ~self.alive,
            lost_now=lost_now,
            fused=fused,
        )
