"""Road features from one range scan, Kalman-filtered (paper eqs. 25-28 and 33-36 inputs).

Pure: :meth:`RoadEstimator.update` takes a :class:`RangeScan` and returns a
frozen :class:`RoadEstimate`; time comes from ``scan.stamp_s`` only.

Extraction (per scan, body frame x forward, y left):

1. Readings are screened: NaN is "no return" (legal); +/-inf, negative,
   below ``min_range_m`` or above ``max_range_m`` are rejected and counted
   (they are treated as unknown, never as "open").
2. Valid returns become points and are clustered in bearing order with an
   adaptive breakpoint rule: neighbours (at most ``max_missing_sectors``
   empty sectors apart) join when their distance is below
   r * dphi / sin(lambda) + 3 sigma + ``cluster_min_gap_m``, i.e. what a
   surface seen at incidence >= lambda produces.  A full-circle scan is
   joined across its seam.
3. A cluster is a *road boundary* if it runs along the side: it reaches
   beside or behind the vehicle (x <= 0), or lies wholly beside the forward
   corridor (|y| > ``corridor_half_width_m``), or is long along x and thin across
   (x extent >= 2 y extent and >= ``boundary_min_length_m``).  Otherwise a
   cluster of >= ``obstacle_min_points`` points whose near face is within
   ``lookahead_m`` is an *obstacle ahead*; the nearest one is used.  Single
   points elsewhere are clutter (spurious returns) and ignored.
4. Boundaries (eqs. 25-28): S_l, S_r are the readings of the sectors
   nearest bearing +theta / -theta (projections use that sector's bearing),
   unless that point belongs to the obstacle (occluded: no measurement).  A
   sector with no return whose neighbours are also empty, in a scan that
   sees other things, is an *open* observation; ``open_confirm_scans`` in a
   row make the side open (S = l = k = inf: no boundary within range).
5. Obstacle (eqs. 33-34): S_1, theta_1 is the left end (highest bearing) of
   the obstacle cluster, S_2, theta_2 the right end.
The channels W_1, W_2 of eqs. 35-36 are not estimated here: the decision
layer takes them from the free gaps beside the obstacle over the whole
look-ahead (:mod:`fleetctl.core.corridor`, :mod:`fleetctl.core.perception`).

Filtering: one filterpy ``KalmanFilter`` over all features (one filter is
~20 us, five would blow the leader-cycle budget), block-independent models:
constant rate for the ranges S_l, S_r, S_1, S_2 (they shrink at the fleet's
speed), constant value for theta_1, theta_2.  Rows without a
measurement get a zero row of H (exactly no information), so one update call
serves any subset.  Each row is gated by its scalar NIS (chi-square, 1 dof)
against ``nis_gate``; ``reinit_after_gated`` gated scans in a row re-seed that
feature (the scene really changed, e.g. a step in the road edge).  A feature
not updated for ``max_coast_s`` is invalid; its covariance keeps growing but
is capped.  After every step P is symmetrised and, if not positive definite
or beyond the cap, its eigenvalues are clipped (the update is in Joseph form:
filterpy's predict/update arithmetic on the filter's x and P, without its
per-call deep copies; H's rows are unit vectors, so H is applied as a column
selection, and while P is exactly block diagonal the innovation covariance is
diagonal and is inverted per row).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field as dc_field
from typing import Mapping

import numpy as np
from filterpy.kalman import KalmanFilter

from fleetctl.core.interfaces import RangeScan
from fleetctl.settings import field


@dataclass(frozen=True)
class EstimatorSettings:
    theta_deg: float = field(30.0, gt=0.0, lt=90.0, doc="bearing of the boundary readings (half the detection angle)")
    range_sigma_m: float = field(0.05, gt=0.0, doc="range noise of the sensor (measurement noise R)")
    obstacle_range_sigma_m: float = field(0.3, gt=0.0, doc="extra noise of an obstacle end's range (partial sectors)")
    bearing_sigma_rad: float | None = field(None, doc="noise of an end's bearing; unset = increment / sqrt(12)")
    q_range_acc: float = field(0.5, gt=0.0, doc="process noise of range rates, m^2/s^3")
    q_bearing: float = field(0.01, gt=0.0, doc="random walk of end bearings, rad^2/s")
    init_rate_sigma: float = field(3.0, gt=0.0, doc="initial sigma of a range rate, m/s")
    nis_gate: float = field(9.0, gt=0.0, doc="chi-square (1 dof) gate per reading; 9 = 3 sigma")
    reinit_after_gated: int = field(3, ge=1, doc="gated scans in a row that re-seed a feature")
    max_coast_s: float = field(1.0, gt=0.0, doc="a feature not updated this long is invalid")
    open_confirm_scans: int = field(2, ge=1, doc="empty scans in a row before a side is declared open")
    open_window_sectors: int = field(1, ge=0, doc="neighbours that must also be empty for 'open'")
    min_returns_for_open: int = field(3, ge=0, doc="a scan with fewer returns is blind, not open")
    corridor_half_width_m: float | None = field(None, gt=0.0, doc="half-width of the forward corridor for obstacles; absent: 1.6 base spacings (8 m at 5 m spacing)")
    lookahead_m: float | None = field(None, gt=0.0, doc="obstacles farther than this are ignored; absent: two thirds of the sensor range (40 m for a 60 m scanner)")
    cluster_incidence_deg: float = field(25.0, gt=0.0, lt=90.0, doc="lambda of the breakpoint rule")
    cluster_min_gap_m: float | None = field(None, ge=0.0, doc="constant part of the breakpoint distance; absent: a quarter of the vehicle width (0.5 m for 2 m vehicles)")
    max_missing_sectors: int = field(0, ge=0, doc="empty sectors a cluster may bridge (0: a ray that saw nothing between two returns means no straight surface joins them; bridging made two grazing returns from opposite walls an obstacle)")
    boundary_min_length_m: float | None = field(None, gt=0.0, doc="x extent of a long thin cluster that is a boundary; absent: one base spacing (5 m)")
    obstacle_min_points: int = field(2, ge=1, doc="points an obstacle cluster needs")
    obstacle_confirm_updates: int = field(2, ge=0, doc="updates after seeding before an obstacle is reported")
    nearest_ray_fraction: float = field(2.0 / 3.0, ge=0.0, le=1.0, doc="where a sector's nearest return lies on a surface seen at grazing incidence, from its centre (0) to its edge towards the nearer neighbour (1): 1 - 1/m for m rays per sector (the SITL's 3: 2/3)")
    var_floor: float = field(1e-10, gt=0.0, doc="eigenvalue floor of P")
    var_cap: float = field(1e6, gt=0.0, doc="eigenvalue cap of P (long dropouts)")


@dataclass(frozen=True)
class RoadEstimate:
    """Filtered features; ``*_valid`` False means "do not use the value"."""

    stamp_s: float
    theta_l_rad: float
    theta_r_rad: float
    S_l: float
    S_r: float
    var_S_l: float
    var_S_r: float
    l_l: float  # S_l sin(theta_l), lateral
    l_r: float  # S_r sin(|theta_r|), a positive magnitude
    k_l: float  # S_l cos(theta_l), forward
    k_r: float
    left_valid: bool
    right_valid: bool
    left_open: bool  # no boundary within range on that side: S = l = k = inf
    right_open: bool
    obstacle_valid: bool
    S_1: float  # left end of the obstacle ahead
    theta_1: float
    S_2: float  # right end
    theta_2: float
    var_S_1: float
    var_theta_1: float
    var_S_2: float
    var_theta_2: float
    l_1: float  # S_1 sin theta_1 (signed, y left)
    l_2: float
    nis: float  # joint NIS of the readings used in the last update
    nis_dim: int
    counters: Mapping[str, int] = dc_field(default_factory=dict)


# state layout: (index, is a range with a rate after it)
_SL, _SR, _S1, _TH1, _S2, _TH2 = 0, 2, 4, 6, 7, 9
_DIM_X = 10
# measurement rows -> state index
_ROW_STATE_T = (_SL, _SR, _S1, _TH1, _S2, _TH2)
_ROW_STATE = np.array(_ROW_STATE_T)
_DIM_Z = len(_ROW_STATE)
_ROWS = np.arange(_DIM_Z)
_RATE_STATES = (_SL, _SR, _S1, _S2)  # followed by their rate
# P's blocks: F, Q, the seeds and (given those) the updates only ever couple a
# range with its rate, so P is exactly block diagonal with these 2x2 blocks
# and 1x1 blocks for the other states
_PAIRS = tuple((i, i + 1) for i in _RATE_STATES)
_SINGLES = (_TH1, _TH2)
# a 2x2 block [[a, b], [b, c]] with a, c > 0 and a c - b^2 > _DET_MARGIN a c is
# positive definite beyond any rounding of this test (and of a Cholesky of it)
_DET_MARGIN = 1e-12
# feature groups: name -> (states, rows)
_GROUPS = {
    "left": ((0, 1), (0,)),
    "right": ((2, 3), (1,)),
    "obstacle": ((4, 5, 6, 7, 8, 9), (2, 3, 4, 5)),
}
_COUNTERS = (
    "scans",
    "rejected_scans",
    "no_return",
    "rejected_nonfinite",
    "rejected_out_of_range",
    "blind_scans",
    "gated_out",
    "reinitialised",
    "occluded",
    "clutter_clusters",
    "covariance_repaired",
)


@dataclass
class _Features:
    z: np.ndarray  # (_DIM_Z,) NaN where absent
    r: np.ndarray  # (_DIM_Z,) measurement variances
    open_l: bool
    open_r: bool
    theta_l: float
    theta_r: float


# the lengths of EstimatorSettings that are derived from the fleet (decision_settings.DERIVED)
DERIVED_LENGTHS = ("corridor_half_width_m", "lookahead_m", "cluster_min_gap_m", "boundary_min_length_m")


class RoadEstimator:
    def __init__(self, settings: EstimatorSettings):
        absent = [k for k in DERIVED_LENGTHS if getattr(settings, k) is None]
        if absent:
            raise ValueError(f"EstimatorSettings {', '.join(absent)} not resolved: decision_settings.resolve_lengths derives them from the fleet")
        self.s = settings
        kf = KalmanFilter(dim_x=_DIM_X, dim_z=_DIM_Z)
        kf.x = np.zeros(_DIM_X)
        kf.P = np.eye(_DIM_X) * self.s.var_cap
        self.kf = kf
        self._H = np.zeros((_DIM_Z, _DIM_X))
        self._eye = np.eye(_DIM_X)
        self._R = np.zeros((_DIM_Z, _DIM_Z))
        # True while every entry of P outside the blocks of _PAIRS / _SINGLES is
        # exactly 0.0 (see _repair_covariance); then S is diagonal
        self._block_diag = True
        self._pair_rows = np.array([i for i, _ in _PAIRS])
        self._pair_cols = np.array([j for _, j in _PAIRS])
        # per set of used rows: (H of those rows, H^T, rows, their states)
        self._sel: dict[tuple[bool, ...], tuple[np.ndarray, np.ndarray, list[int], list[int]]] = {}
        self._t: float | None = None
        self._init = {g: False for g in _GROUPS}
        self._last = {g: -math.inf for g in _GROUPS}
        self._gated = {g: 0 for g in _GROUPS}
        self._hits = {g: 0 for g in _GROUPS}  # updates since the last (re)seed
        self._open = {"left": 0, "right": 0}
        self._counters = {c: 0 for c in _COUNTERS}
        self._geom_key = None
        # F, Q per dt: stamps like 0.1 * i give a few distinct rounded differences
        self._fq: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._last_estimate: RoadEstimate | None = None
        self._theta = (math.radians(self.s.theta_deg), -math.radians(self.s.theta_deg))
        self._sin_lambda = math.sin(math.radians(self.s.cluster_incidence_deg))
        self._gap_const = 3.0 * self.s.range_sigma_m + self.s.cluster_min_gap_m

    # ------------------------------------------------------------------ public
    def update(self, scan: RangeScan) -> RoadEstimate:
        c = self._counters
        c["scans"] += 1
        t = float(scan.stamp_s)
        ranges = np.asarray(scan.ranges_m, dtype=float).ravel()
        bad_meta = (
            not math.isfinite(t)
            or not math.isfinite(scan.increment_rad)
            or scan.increment_rad <= 0.0
            or not math.isfinite(scan.first_bearing_rad)
            or len(ranges) == 0
            or (self._t is not None and t < self._t)
        )
        if bad_meta:
            c["rejected_scans"] += 1
            if self._last_estimate is None:
                return self._estimate(self._t if self._t is not None else 0.0, None, 0.0, 0)
            return dataclasses.replace(self._last_estimate, counters=dict(c))
        if self._t is not None and t > self._t:
            self._predict(t - self._t)
        self._t = t
        feats = self._extract(scan, ranges)
        nis, nis_dim = self._correct(t, feats)
        self._repair_covariance()
        est = self._estimate(t, feats, nis, nis_dim)
        self._last_estimate = est
        return est

    @property
    def counters(self) -> dict[str, int]:
        return dict(self._counters)

    # --------------------------------------------------------------- filtering
    def _predict(self, dt: float) -> None:
        fq = self._fq.get(dt)
        if fq is None:  # scans come at a fixed rate: build F and Q once per distinct dt
            if len(self._fq) >= 16:
                self._fq.clear()  # jittery stamps: keep the cache small
            fq = self._fq[dt] = self._transition(dt)
        F, Q = fq
        # KalmanFilter.predict's arithmetic (alpha = 1), without its bookkeeping copies
        kf = self.kf
        kf.x = np.dot(F, kf.x)
        kf.P = np.dot(np.dot(F, kf.P), F.T) + Q

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        s = self.s
        F = np.eye(_DIM_X)
        Q = np.zeros((_DIM_X, _DIM_X))
        qa = s.q_range_acc * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        for i in _RATE_STATES:
            F[i, i + 1] = dt
            Q[i : i + 2, i : i + 2] = qa
        Q[_TH1, _TH1] = Q[_TH2, _TH2] = s.q_bearing * dt
        return F, Q

    def _correct(self, t: float, f: _Features) -> tuple[float, int]:
        s, kf, c = self.s, self.kf, self._counters
        flags = {"left": f.open_l, "right": f.open_r}
        for g, is_open in flags.items():
            self._open[g] = self._open[g] + 1 if is_open else 0
        # scalar NIS of every row, in plain floats; NaN rows (absent readings) compare False.
        # Seeding below only touches the seeded group's states, whose rows are then not
        # used, so xs / Pd stay exact for the rows the update uses.
        xs = kf.x.tolist()
        Pd = kf.P.diagonal().tolist()
        z, r = f.z, f.r
        gate = s.nis_gate
        use = [False] * _DIM_Z
        for g, (_states, rows) in _GROUPS.items():
            if not all(z[i] == z[i] for i in rows):
                continue  # feature absent this scan: carried by prediction
            if not self._init[g] or self._stale(g, t):
                self._seed(g, f)
                continue
            gated = False
            for i in rows:
                j = _ROW_STATE_T[i]
                y = z[i] - xs[j]
                if y * y / (Pd[j] + r[i]) > gate:
                    gated = True
            if gated:
                c["gated_out"] += 1
                self._gated[g] += 1
                if self._gated[g] >= s.reinit_after_gated:
                    self._seed(g, f)
                continue
            self._gated[g] = 0
            self._last[g] = t
            self._hits[g] += 1
            for i in rows:
                use[i] = True
        if not any(use):
            return 0.0, 0
        if self._block_diag:
            return self._update_rows(use, f, xs, Pd)
        used = np.array(use)
        zz = np.asarray(z, dtype=float)
        H, R = self._H, self._R
        H[_ROWS, _ROW_STATE] = used  # a zero row of H is exactly "no information"
        R[_ROWS, _ROWS] = np.where(used, np.asarray(r, dtype=float), 1.0)
        self._update(np.where(used, zz, 0.0), R, H)
        # unused rows have y = 0 and no cross terms in S, so the full form is the joint NIS of the used ones
        return float(kf.y @ kf.SI @ kf.y), int(used.sum())

    def _update_rows(self, use: list[bool], f: _Features, xs: list[float], Pd: list[float]) -> tuple[float, int]:
        """The Joseph-form update of _update for a block-diagonal P, with the same numbers.

        H's used rows are unit vectors e_u, so H x = x[u], P H^T = P[:, u] and
        S = P[u, u] + R, which is diagonal because no two used states share a block
        of P (one measured state per block); its inverse is 1 / S per row, exactly
        what LU inversion of a diagonal matrix gives.  K = P[:, u] / S column by
        column, K H is K scattered into the columns u, and K R K^T = (K r) K^T.
        Every sum _update's matrix products form over the zero entries of H, SI and
        the off-block zeros of P collapses to the same single products here.
        """
        key = tuple(use)
        sel = self._sel.get(key)
        if sel is None:  # at most 2^3 sets (groups are used whole)
            rows = [i for i in range(_DIM_Z) if use[i]]
            states = [_ROW_STATE_T[i] for i in rows]
            Hu = np.zeros((len(rows), _DIM_X))
            Hu[np.arange(len(rows)), states] = 1.0
            sel = self._sel[key] = (Hu, Hu.T.copy(), rows, states)
        Hu, HuT, rows, states = sel
        z, r = f.z, f.r
        y = [z[i] - xs[j] for i, j in zip(rows, states)]
        si = [1.0 / (Pd[j] + r[i]) for i, j in zip(rows, states)]
        if not all(math.isfinite(v) for v in y):
            # x is not finite: the dense form spreads that to every state; keep its numbers
            self._block_diag = False
            used = np.array(use)
            H, R = self._H, self._R
            H[_ROWS, _ROW_STATE] = used
            R[_ROWS, _ROWS] = np.where(used, np.asarray(r, dtype=float), 1.0)
            self._update(np.where(used, np.asarray(z, dtype=float), 0.0), R, H)
            return float(self.kf.y @ self.kf.SI @ self.kf.y), int(used.sum())
        kf = self.kf
        P = kf.P
        # products with unit vectors select / scatter exactly (1.0 * v plus exact zeros)
        K = np.dot(P, HuT) * np.array(si)
        kf.x = kf.x + np.dot(K, np.array(y))
        I_KH = self._eye - np.dot(K, Hu)
        kf.P = np.dot(np.dot(I_KH, P), I_KH.T) + np.dot(K * np.array([r[i] for i in rows]), K.T)
        nis = 0.0
        for a, b in zip(y, si):
            nis += a * b * a
        return float(nis), len(rows)

    def _update(self, z: np.ndarray, R: np.ndarray, H: np.ndarray) -> None:
        """KalmanFilter.update's arithmetic (Joseph form), op for op, without its
        deep copies (the filter holds x, P, y, S, SI, K; x_post/P_post are not kept).
        Used while P is not known to be block diagonal; _update_rows otherwise."""
        kf = self.kf
        kf.y = z - np.dot(H, kf.x)
        PHT = np.dot(kf.P, H.T)
        kf.S = np.dot(H, PHT) + R
        kf.SI = np.linalg.inv(kf.S)
        kf.K = np.dot(PHT, kf.SI)
        kf.x = kf.x + np.dot(kf.K, kf.y)
        I_KH = self._eye - np.dot(kf.K, H)
        kf.P = np.dot(np.dot(I_KH, kf.P), I_KH.T) + np.dot(np.dot(kf.K, R), kf.K.T)
        kf.z = z

    def _seed(self, g: str, f: _Features) -> None:
        """(Re)start a feature at its measurement, uncorrelated with the others."""
        states, rows = _GROUPS[g]
        kf, s = self.kf, self.s
        P = kf.P
        P[list(states), :] = 0.0
        P[:, list(states)] = 0.0
        for row in rows:
            i = _ROW_STATE[row]
            kf.x[i] = f.z[row]
            P[i, i] = f.r[row]
            if i in _RATE_STATES:
                kf.x[i + 1] = 0.0
                P[i + 1, i + 1] = s.init_rate_sigma**2
        if self._init[g]:
            self._counters["reinitialised"] += 1
        self._init[g] = True
        self._gated[g] = 0
        self._hits[g] = 0
        self._last[g] = self._t if self._t is not None else 0.0

    def _repair_covariance(self) -> None:
        s = self.s
        P = self.kf.P
        P = 0.5 * (P + P.T)
        d = P.diagonal().tolist()
        # np.max would return NaN (not above the cap) if any diagonal is NaN
        if all(v == v for v in d) and max(d) > s.var_cap:
            # congruence with a positive diagonal keeps P positive definite and caps it
            dd = P.diagonal()
            scale = np.sqrt(np.minimum(1.0, s.var_cap / np.maximum(dd, s.var_floor)))
            P = P * scale[:, None] * scale[None, :]
            d = P.diagonal().tolist()
        if not (self._block_diag and self._blocks_pd(P, d)):
            try:
                np.linalg.cholesky(P)
            except np.linalg.LinAlgError:
                self._counters["covariance_repaired"] += 1
                P = np.where(np.isfinite(P), P, 0.0)
                vals, vecs = np.linalg.eigh(P)
                P = (vecs * np.clip(vals, s.var_floor, s.var_cap)) @ vecs.T
                P = 0.5 * (P + P.T)
                self._block_diag = False  # eigenvectors mix blocks: rounding leaves tiny off-block terms
            if self._block_diag and not np.all(np.isfinite(P)):
                self._block_diag = False  # 0 * inf in the products would not stay 0
        self.kf.P = P

    def _blocks_pd(self, P: np.ndarray, d: list[float]) -> bool:
        """Sufficient test that the (exactly) block-diagonal P is positive definite.

        Why P stays block diagonal: it starts diagonal; F and Q only couple a range
        with its rate; a seed zeroes its states' rows and columns and sets a
        diagonal; the used rows of an update measure at most one state per block, so
        S is diagonal and K = P H^T S^-1 and every product of the Joseph form only
        combine entries within a block (all other terms are products with an exact
        0.0, which stay exact zeros for finite P); symmetrising and the congruence
        cap scale entries in place.  Only the eigenvalue repair (and non-finite
        entries) can break this, and they clear ``_block_diag``.

        Why it is (mathematically) SPD after an update: (I - KH) P (I - KH)^T is
        PSD for an SPD prior P, and K R K^T with R > 0 is PD on the range of K;
        together with the unobserved directions, where (I - KH) is the identity,
        the sum is PD.  The test below does not rely on that (rounding, tiny R):
        a block-diagonal symmetric matrix is PD iff every block is; a 1x1 block iff
        it is > 0; [[a, b], [b, c]] iff a > 0 and a c - b^2 > 0, checked with a
        relative margin far above the rounding of the test, so that Cholesky would
        succeed as well.  Any doubt (NaN, inf, a thin block) returns False, and the
        caller falls back to the Cholesky test.
        """
        for i in _SINGLES:
            if not 0.0 < d[i] < math.inf:
                return False
        off = P[self._pair_rows, self._pair_cols].tolist()
        for (i, j), b in zip(_PAIRS, off):
            a, c = d[i], d[j]
            if not (0.0 < a < math.inf and 0.0 < c < math.inf):
                return False
            ac = a * c
            if not (ac < math.inf and ac - b * b > _DET_MARGIN * ac):
                return False
        return True

    def _stale(self, g: str, t: float) -> bool:
        return t - self._last[g] > self.s.max_coast_s

    def _open_confirmed(self, g: str) -> bool:
        return self._open.get(g, 0) >= self.s.open_confirm_scans

    # -------------------------------------------------------------- extraction
    def _geometry(self, scan: RangeScan, n: int):
        key = (scan.first_bearing_rad, scan.increment_rad, n)
        if key != self._geom_key:
            b = scan.first_bearing_rad + scan.increment_rad * np.arange(n)
            full = scan.increment_rad * n >= 2.0 * math.pi - 1e-9
            sec = tuple(int(np.argmin(np.abs(_wrap(b - th)))) for th in self._theta)
            # rows x, y, r of a point: r * (cos, sin, 1) (times 1.0 is exact)
            csr = np.vstack((np.cos(b), np.sin(b), np.ones(n)))
            self._geom = (b.tolist(), csr, full, sec, round(2.0 * math.pi / scan.increment_rad))
            self._geom_key = key
        return self._geom

    def _extract(self, scan: RangeScan, ranges: np.ndarray) -> _Features:
        # ~70 sectors: the cost is the number of numpy calls, not their size
        s, c = self.s, self._counters
        n = len(ranges)
        bl, csr, full, (sec_l, sec_r), n_circle = self._geometry(scan, n)
        lo_r, hi_r = max(scan.min_range_m, 0.0), scan.max_range_m
        nan = np.isnan(ranges)
        n_nan = int(np.count_nonzero(nan))
        if math.isfinite(lo_r) and math.isfinite(hi_r):
            # finite bounds: NaN fails both comparisons and +/-inf one, so this is
            # "not NaN, not inf, not out of range"; the rejected ones are split only if any
            good = (ranges >= lo_r) & (ranges <= hi_r)
            idx = good.nonzero()[0]
            rejected = n - n_nan - len(idx)
            n_inf = int(np.count_nonzero(np.isinf(ranges))) if rejected else 0
            n_oor = rejected - n_inf
        else:
            nonfinite = np.isinf(ranges)
            # comparisons with NaN are False (no warning), so NaN and inf never count as out of range here
            out_of_range = ~nonfinite & ((ranges < lo_r) | (ranges > hi_r))
            good = ~(nan | nonfinite | out_of_range)
            idx = good.nonzero()[0]
            n_inf = int(np.count_nonzero(nonfinite))
            n_oor = int(np.count_nonzero(out_of_range))
        c["no_return"] += n_nan
        c["rejected_nonfinite"] += n_inf
        c["rejected_out_of_range"] += n_oor
        m = len(idx)
        z = [math.nan] * _DIM_Z
        r = [s.range_sigma_m**2] * _DIM_Z
        blind = m < max(s.min_returns_for_open, 1)
        if blind:
            c["blind_scans"] += 1
        feats = _Features(z, r, False, False, bl[sec_l], bl[sec_r])
        if m == 0:
            return feats
        # points in scan order; a full circle repeats the first one at the end (its seam pair)
        ie = np.concatenate((idx, idx[:1])) if full and m > 1 else idx
        pts = ranges[ie] * csr[:, ie]
        pts, ids, starts, counts = self._cluster(ie, pts, m, full, scan.increment_rad, n_circle)
        rr = pts[2]
        mn = np.minimum.reduceat(pts[:2], starts, axis=1)
        mx = np.maximum.reduceat(pts[:2], starts, axis=1)
        xmin, ymin = mn
        xext, yext = mx - mn
        k = len(starts)
        # x >= max(2 y, L) is x >= 2 y and x >= L (no NaN here)
        # a cluster wholly beside the forward corridor is a road edge; one that reaches into it
        # is in the way, however far it extends sideways (a wide block, or a face seen while
        # the leader turns towards its channel: the corridor is in the body frame)
        boundary = (
            (xmin <= 0.0)
            | (ymin > s.corridor_half_width_m)
            | (mx[1] < -s.corridor_half_width_m)
            | (xext >= np.maximum(2.0 * yext, s.boundary_min_length_m))
        )
        obstacle = (counts >= s.obstacle_min_points) & (xmin <= s.lookahead_m) & ~boundary
        cand = obstacle.nonzero()[0]
        # boundary and obstacle are disjoint: the rest is clutter
        c["clutter_clusters"] += k - int(np.count_nonzero(boundary)) - len(cand)
        obs_sectors: set[int] = set()
        ob = -1
        if len(cand):
            ob = int(cand[xmin[cand].argmin()]) if len(cand) > 1 else int(cand[0])
            lo = int(starts[ob])
            hi = lo + int(counts[ob]) - 1
            ends_ids = ids[lo : hi + 1].tolist()
            obs_sectors = set(ends_ids)
            bsig = s.bearing_sigma_rad if s.bearing_sigma_rad is not None else scan.increment_rad / math.sqrt(12.0)
            sig_S = s.range_sigma_m**2 + s.obstacle_range_sigma_m**2
            # scan order is increasing bearing: the last point is the left end
            z[2], z[3], z[4], z[5] = float(rr[hi]), bl[ends_ids[-1]], float(rr[lo]), bl[ends_ids[0]]
            r[2], r[3], r[4], r[5] = sig_S, bsig**2, sig_S, bsig**2
        # boundaries at +/- theta
        for row, sec in ((0, sec_l), (1, sec_r)):
            if good[sec]:
                if sec in obs_sectors:
                    c["occluded"] += 1
                else:
                    z[row] = float(ranges[sec])
            elif nan[sec] and not blind:
                w = s.open_window_sectors
                neigh = (
                    [j % n for j in range(sec - w, sec + w + 1)] if full else range(max(sec - w, 0), min(sec + w, n - 1) + 1)
                )
                if all(nan[j] for j in neigh):
                    if row == 0:
                        feats.open_l = True
                    else:
                        feats.open_r = True
        return feats

    def _cluster(self, ie, pts, m: int, full: bool, inc: float, n_circle: int):
        """Breakpoint clustering of the m points (rows x, y, r; a full circle has the
        first point again at the end).  Returns the points, their sectors, the start
        and size of each cluster, in cluster order (clusters contiguous)."""
        s = self.s
        if m == 1:
            return pts, ie, np.zeros(1, dtype=int), np.ones(1, dtype=int)
        # every point with the next one (around the circle for a full scan)
        gaps = ie[1:] - ie[:-1]
        if full:
            gaps[-1] += n_circle  # idx[0] + n_circle - idx[-1]
        d = pts[:2, 1:] - pts[:2, :-1]
        dist = np.hypot(d[0], d[1])
        limit = np.minimum(pts[2, 1:], pts[2, :-1]) * (gaps * (inc / self._sin_lambda)) + self._gap_const
        brk = (gaps > s.max_missing_sectors + 1) | (dist > limit)
        cuts = brk.nonzero()[0]
        if not full:
            se = np.concatenate(([0], cuts + 1, [m]))
        elif len(cuts) == 0:
            return pts[:, :m], ie[:m], np.zeros(1, dtype=int), np.full(1, m)
        else:
            # start just after the first break so the cluster across the seam is contiguous
            first = int(cuts[0]) + 1
            pts = np.concatenate((pts[:, first:m], pts[:, :first]), axis=1)
            ie = np.concatenate((ie[first:m], ie[:first]))
            se = np.concatenate(([0], (cuts[1:] + 1 - first) % m, [m]))
        starts = se[:-1]
        return pts, ie, starts, se[1:] - starts

    # ------------------------------------------------------------------ output
    def _estimate(self, t: float, f: _Features | None, nis: float, nis_dim: int) -> RoadEstimate:
        # plain floats once: indexing numpy arrays element by element is the slow part here
        x = self.kf.x.tolist()
        P = self.kf.P.diagonal().tolist()
        th_l, th_r = (f.theta_l, f.theta_r) if f is not None else self._theta

        def valid(g: str) -> bool:
            return self._init[g] and not self._stale(g, t)

        confirmed = self._hits["obstacle"] >= self.s.obstacle_confirm_updates

        left_open = self._open_confirmed("left")
        right_open = self._open_confirmed("right")
        S_l = math.inf if left_open else x[_SL]
        S_r = math.inf if right_open else x[_SR]
        ob = valid("obstacle") and confirmed
        S_1, th_1, S_2, th_2 = x[_S1], x[_TH1], x[_S2], x[_TH2]
        if not ob:
            S_1 = S_2 = th_1 = th_2 = math.nan
        return _new_estimate(
            {
                "stamp_s": t,
                "theta_l_rad": th_l,
                "theta_r_rad": th_r,
                "S_l": S_l,
                "S_r": S_r,
                "var_S_l": math.inf if left_open else P[_SL],
                "var_S_r": math.inf if right_open else P[_SR],
                "l_l": S_l * math.sin(th_l) if not left_open else math.inf,
                "l_r": S_r * math.sin(-th_r) if not right_open else math.inf,
                "k_l": S_l * math.cos(th_l) if not left_open else math.inf,
                "k_r": S_r * math.cos(th_r) if not right_open else math.inf,
                "left_valid": left_open or valid("left"),
                "right_valid": right_open or valid("right"),
                "left_open": left_open,
                "right_open": right_open,
                "obstacle_valid": ob,
                "S_1": S_1,
                "theta_1": th_1,
                "S_2": S_2,
                "theta_2": th_2,
                "var_S_1": P[_S1],
                "var_theta_1": P[_TH1],
                "var_S_2": P[_S2],
                "var_theta_2": P[_TH2],
                "l_1": S_1 * math.sin(th_1) if ob else math.nan,
                "l_2": S_2 * math.sin(th_2) if ob else math.nan,
                "nis": nis,
                "nis_dim": nis_dim,
                "counters": dict(self._counters),
            }
        )


_ESTIMATE_FIELDS = tuple(f.name for f in dataclasses.fields(RoadEstimate))


def _new_estimate(values: dict) -> RoadEstimate:
    """RoadEstimate(**values) for ``values`` naming every field in field order,
    without the frozen dataclass __init__'s object.__setattr__ per field (29
    of them: ~5 us a scan, 0.3 us this way); the same object, field for field."""
    if tuple(values) != _ESTIMATE_FIELDS:
        return RoadEstimate(**values)  # anything else: __init__ says what is wrong
    est = object.__new__(RoadEstimate)
    est.__dict__.update(values)
    return est


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
