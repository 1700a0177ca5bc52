"""Tracking the offset of one sensor channel over time, from reference readings.

A *reference reading* is a set of raw readings of a channel taken while the part stands at a
known pose (in the paper's cell: while the Rotation loop holds the rod at ``p_ref``, sensor 1
looks at it from the reference distance). At that pose the channel should read its *baseline*
(what it read there when the offset was 0); what it reads more is the channel's offset:

    y = combine(readings) − baseline,        R = σ² / m + σ_pose²

(``σ`` the noise of one reading, ``m`` the readings combined, ``σ_pose`` how far the pose's own
uncertainty moves the reading). The offset is a random walk, ``o_t = o_{t−1} + w``, ``w ~ N(0,
q·Δ)`` with ``Δ`` the seconds (or the readings) since the last update, observed as
``y = o + v``, ``v ~ N(0, R)``: a scalar Kalman filter. Two things make it robust:

- **Innovation gating.** ``z = (y − o) / √(P + R)``. A reading with ``|z| > gate`` is an
  *outlier*: in ``huber`` mode it is counted linearly (its weight is ``gate / |z|``, so it
  moves the offset by at most ``gate · P / √(P + R) ≤ gate · √P``), in ``reject`` mode it does
  not move it at all; either way it is counted.
- **Steps.** A one-sided CUSUM of the innovations, each clipped to the gate, less an allowance
  ``k`` (0.5), over readings that agree with each other (an outlier more than ``gate`` σ from
  the run's mean starts a new run), reaching ``h = step_after · (gate − k)`` is a step (a
  sensor knocked): the offset is set to the precision-weighted mean of the run's ``y`` and its
  variance to theirs. So ``step_after`` outliers in a row are a step, one is not; a shift
  inside the gate (which a Kalman filter with a small variance follows only slowly) is one
  after a few more readings.

Everything is pure: the array functions (:func:`predict`, :func:`observation`,
:func:`update`, :func:`track`) broadcast over numpy arrays; :class:`OffsetTracker` is a small
frozen state with ``to_dict``/``from_dict`` (like :class:`changecal.method.drift.Monitor`) that
the service stores per sensor. :func:`capped` bounds how far an *applied* offset may follow
the tracked one in one update, :func:`bounded` also how far it may go by itself from the offset
a person last decided (beyond, a person decides); :func:`pose_variance` is the pose term ``σ_pose²`` of a part
within ``± x_uncertainty`` of its pose.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

import numpy as np

from changecal.method.readings import combine

__all__ = [
    "GatingMode",
    "OffsetConfig",
    "OffsetTracker",
    "StepResult",
    "Update",
    "bounded",
    "capped",
    "observation",
    "pose_variance",
    "predict",
    "steady_state",
    "track",
    "update",
]

GatingMode = Literal["huber", "reject"]


@dataclass(frozen=True)
class OffsetConfig:
    """The filter's parameters, in the channel's units (counts, volts, …).

    - ``process_var``: ``q``, the random walk's variance per ``per`` (``second``: per second
      since the last update; ``reading``: per update, whatever the time between).
    - ``initial_var``: the variance of the offset before any reading (the baseline's own
      uncertainty).
    - ``gate``: ``|z|`` beyond which a reading is an outlier.
    - ``mode``: ``huber`` (an outlier counts linearly) or ``reject`` (it does not count).
    - ``step_after``: outliers in a row on one side that are a step (≥ 2: one is a spike);
      with ``allowance`` (``k``) it sets the run's threshold ``h = step_after · (gate − k)``,
      which smaller innovations of one sign reach too, after more readings.
    - ``max_var``: the variance never grows beyond this by the random walk alone (a sensor
      not read for a week is uncertain, not infinitely so).
    - ``rate_sigma``, ``rate_time``: the offset's *rate* (a warm-up drifts one way for a while)
      as a second state: a mean-reverting random walk (Ornstein–Uhlenbeck) with stationary σ
      ``rate_sigma`` (units per ``per``) and correlation time ``rate_time``; the level moves by
      the rate as well as by its own walk. A filter of the level alone lags a ramp by about
      rate / gain; with the rate it follows it, and the rate's decay keeps a long gap (a night)
      from extrapolating a warm-up for hours. 0 (the default): the level only.
    """

    process_var: float = 1e-3
    per: Literal["second", "reading"] = "second"
    initial_var: float = 1.0
    gate: float = 3.0
    mode: GatingMode = "huber"
    step_after: int = 2
    allowance: float = 0.5
    max_var: float = math.inf
    rate_sigma: float = 0.0
    rate_time: float = 600.0

    @property
    def trend(self) -> bool:
        """Whether the offset has a rate (a warm-up's slope) as well as a level."""
        return self.rate_sigma > 0

    @property
    def step_threshold(self) -> float:
        return self.step_after * (self.gate - self.allowance)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.process_var) and self.process_var >= 0):
            raise ValueError(f"process_var must be a finite number >= 0, got {self.process_var!r}")
        if not (math.isfinite(self.initial_var) and self.initial_var > 0):
            raise ValueError(f"initial_var must be a finite number > 0, got {self.initial_var!r}")
        if not (math.isfinite(self.gate) and self.gate > 0):
            raise ValueError(f"gate must be a finite number > 0, got {self.gate!r}")
        if self.per not in ("second", "reading"):
            raise ValueError(f"per must be 'second' or 'reading', got {self.per!r}")
        if self.mode not in ("huber", "reject"):
            raise ValueError(f"mode must be 'huber' or 'reject', got {self.mode!r}")
        if self.step_after < 2:
            raise ValueError("step_after must be at least 2 (one outlier is a spike)")
        if not self.max_var > 0:
            raise ValueError("max_var must be > 0")
        if not 0 <= self.allowance < self.gate:
            raise ValueError("allowance must be >= 0 and below the gate")
        if not (math.isfinite(self.rate_sigma) and self.rate_sigma >= 0):
            raise ValueError(f"rate_sigma must be a finite number >= 0, got {self.rate_sigma!r}")
        if not (math.isfinite(self.rate_time) and self.rate_time > 0):
            raise ValueError(f"rate_time must be a finite number > 0, got {self.rate_time!r}")


# ----------------------------------------------------------------------------- array functions


def predict(offset: np.ndarray | float, variance: np.ndarray | float,
            elapsed: np.ndarray | float, process_var: float,
            max_var: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """The random walk's prediction after ``elapsed`` (seconds or readings, ≥ 0): the offset
    stays, its variance grows by ``process_var · elapsed`` (at most to ``max_var``, never below
    what it was). Shapes broadcast; returns arrays."""
    o = np.asarray(offset, dtype=float)
    p = np.asarray(variance, dtype=float)
    dt = np.maximum(np.asarray(elapsed, dtype=float), 0.0)
    grown = np.minimum(p + process_var * dt, max(max_var, 0.0))
    return o + 0.0, np.maximum(grown, p)


def observation(values: float | Sequence[float] | np.ndarray, baseline: float,
                sigma: float | None = None, pose_var: float = 0.0) -> tuple[float, float]:
    """One reference reading as an observation of the offset: ``(y, R)``.

    ``values``: the channel's raw readings at the known pose, shape (m,) (or one number),
    combined as everywhere (:func:`changecal.method.readings.combine`); ``baseline``: what the
    channel read there at offset 0; ``sigma``: σ of one reading (``None``: 0, the pose term
    alone); ``pose_var``: the pose's own variance carried to the reading. ``R = σ²/m +
    pose_var``, never 0 (a floor of 1e-12 keeps the filter defined)."""
    arr = np.atleast_1d(np.asarray(values, dtype=float))
    y = combine(arr) - float(baseline)
    s = 0.0 if sigma is None else float(sigma)
    if not (math.isfinite(s) and s >= 0 and math.isfinite(pose_var) and pose_var >= 0):
        raise ValueError("sigma and pose_var must be finite numbers >= 0")
    r = s * s / arr.size + float(pose_var)
    if not math.isfinite(y):
        raise ValueError("the observation is not a finite number")
    return float(y), max(r, 1e-12)


def pose_variance(slope: float, x_uncertainty: float) -> float:
    """The variance a pose anywhere within ``± x_uncertainty`` (uniformly, in task units) adds
    to a reading whose signal moves by ``slope`` per task unit there: ``(slope · u)² / 3``."""
    return (abs(slope) * x_uncertainty) ** 2 / 3.0


@dataclass(frozen=True)
class Update:
    """One gated Kalman update, element-wise (arrays of one shape).

    ``offset``/``variance`` after it; ``innovation`` ``y − o``; ``z`` the innovation in σ of
    ``√(P + R)``; ``weight`` the reading's weight (1 inside the gate, ``gate/|z|`` outside in
    ``huber`` mode, 0 in ``reject`` mode); ``outlier`` ``|z| > gate``.
    """

    offset: np.ndarray
    variance: np.ndarray
    innovation: np.ndarray
    z: np.ndarray
    weight: np.ndarray
    outlier: np.ndarray


def update(offset: np.ndarray | float, variance: np.ndarray | float, y: np.ndarray | float,
           r: np.ndarray | float, *, gate: float = 3.0, mode: GatingMode = "huber") -> Update:
    """The gated update of prior ``(offset, variance)`` by observations ``(y, r)``.

    Shapes broadcast. A weight ``w`` scales the reading's information (its variance becomes
    ``(P + R)/w − P``), so the gain is ``K = w · P / (P + R)``, the offset moves by ``K · ν``
    and the variance shrinks to ``(1 − K) · P``. An outlier in ``huber`` mode therefore moves
    the offset by exactly ``gate · P / √(P + R)``."""
    o = np.asarray(offset, dtype=float)
    p = np.asarray(variance, dtype=float)
    yy = np.asarray(y, dtype=float)
    rr = np.maximum(np.asarray(r, dtype=float), 1e-12)
    s = p + rr
    nu = yy - o
    z = nu / np.sqrt(s)
    outlier = np.abs(z) > gate
    if mode == "reject":
        w = np.where(outlier, 0.0, 1.0)
    else:
        w = np.where(outlier, gate / np.maximum(np.abs(z), 1e-300), 1.0)
    k = w * p / s
    return Update(offset=o + k * nu, variance=(1.0 - k) * p, innovation=nu, z=z, weight=w,
                  outlier=outlier)


def steady_state(process_var: float, r: float) -> tuple[float, float]:
    """The filter's steady state with one reading of variance ``r`` per unit of
    ``process_var``: (prior variance ``P⁻``, gain ``K``). The ramp ``a`` per update is then
    followed with the lag ``a (1 − K) / K`` (inside the gate)."""
    if process_var <= 0:
        return 0.0, 0.0
    # P⁻ = P + q, P = (1 − K) P⁻, K = P⁻ / (P⁻ + r): P⁻² − q P⁻ − q r = 0
    prior = 0.5 * (process_var + math.sqrt(process_var ** 2 + 4.0 * process_var * r))
    return prior, prior / (prior + r)


# ----------------------------------------------------------------------------- the stateful tracker


@dataclass(frozen=True)
class StepResult:
    """What one reading did: ``y``/``r`` the observation; ``prior``/``prior_var`` the offset
    before it (after the random walk's growth); ``offset``/``variance`` after; ``z`` the
    innovation in σ; ``weight``; ``outlier``; ``step`` True when this reading completed a run of
    outliers that was taken as a step; ``rejected`` True when it did not move the offset."""

    y: float
    r: float
    prior: float
    prior_var: float
    offset: float
    variance: float
    z: float
    weight: float
    outlier: bool
    step: bool
    rejected: bool


@dataclass(frozen=True)
class OffsetTracker:
    """A channel's tracked offset: the filter's state and its counters.

    ``offset``/``variance`` the estimate; ``t`` the time of the last update (seconds, any
    epoch; ``None`` before the first); ``readings`` updates so far; ``outliers`` and
    ``rejected`` counted; the current run on one side (``run_sign``, its sum ``run_g``, its
    readings' ``y`` and ``r``), which becomes a step at ``config.step_threshold``; with a
    trend (``config.rate_sigma``), the ``rate`` per unit of time, its variance and its
    covariance with the offset.
    """

    offset: float = 0.0
    variance: float = 1.0
    t: float | None = None
    readings: int = 0
    outliers: int = 0
    rejected: int = 0
    steps: int = 0
    run_sign: int = 0
    run_g: float = 0.0
    run_y: tuple[float, ...] = ()
    run_r: tuple[float, ...] = ()
    last_z: float | None = None
    rate: float = 0.0
    rate_var: float = 0.0
    cov: float = 0.0   # between the offset and its rate

    @classmethod
    def start(cls, config: OffsetConfig, *, offset: float = 0.0,
              t: float | None = None) -> OffsetTracker:
        return cls(offset=float(offset), variance=config.initial_var, t=t,
                   rate_var=config.rate_sigma ** 2)

    @property
    def sigma(self) -> float:
        return math.sqrt(max(self.variance, 0.0))

    def predicted(self, config: OffsetConfig, t: float | None = None) -> OffsetTracker:
        """The state at time ``t`` (per second) or at the next reading (per reading), before
        the reading is used: the variance grown by the random walk."""
        if config.per == "reading":
            elapsed = 1.0 if self.readings else 0.0
        else:
            elapsed = 0.0 if (t is None or self.t is None) else max(0.0, t - self.t)
        if not config.trend:
            _, p = predict(self.offset, self.variance, elapsed, config.process_var,
                           config.max_var)
            return replace(self, variance=float(p))
        # the level and its mean-reverting rate over `elapsed`: x' = F x, P' = F P Fᵀ + Q
        a = math.exp(-elapsed / config.rate_time)
        b = config.rate_time * (1.0 - a)            # ∫ of the decaying rate over the gap
        poo = (self.variance + 2.0 * b * self.cov + b * b * self.rate_var
               + config.process_var * elapsed)
        pov = a * (self.cov + b * self.rate_var)
        pvv = a * a * self.rate_var + config.rate_sigma ** 2 * (1.0 - a * a)
        poo = min(poo, config.max_var)
        return replace(self, offset=self.offset + b * self.rate, variance=float(poo),
                       rate=a * self.rate, rate_var=float(pvv), cov=float(pov))

    def step(self, y: float, r: float, config: OffsetConfig, *, t: float | None = None
             ) -> tuple[OffsetTracker, StepResult]:
        """Use one observation ``(y, r)`` (:func:`observation`) taken at time ``t``. A time
        before the last update's counts as that time (no random walk in between, and the
        state's time never goes back: readings may come from clocks that disagree a little)."""
        if not (math.isfinite(y) and math.isfinite(r) and r >= 0):
            raise ValueError("the observation must be finite, with a variance >= 0")
        t = _not_before(t, self.t)
        prior = self.predicted(config, t)
        u = update(prior.offset, prior.variance, y, r, gate=config.gate, mode=config.mode)
        z = float(u.z)
        outlier = bool(u.outlier)
        sign = 1 if z > 0 else -1
        run_sign, run_g = prior.run_sign, prior.run_g
        run_y, run_r = prior.run_y, prior.run_r
        offset, variance = float(u.offset), float(u.variance)
        weight = float(u.weight)
        rate, rate_var, cov = prior.rate, prior.rate_var, prior.cov
        if config.trend and prior.variance > 0:
            # the level's update is the scalar one (the reading sees the level only); the rate
            # moves with it through their covariance, and loses the same share of its variance
            ratio = prior.cov / prior.variance
            f = (prior.variance - variance) / prior.variance
            rate = prior.rate + ratio * (offset - prior.offset)
            rate_var = max(prior.rate_var - f * prior.cov * ratio, 0.0)
            cov = prior.cov * (1.0 - f)
        step = False
        # the run: a one-sided CUSUM of the innovations (clipped to the gate, so that one
        # outlier adds at most gate − k), of readings that agree with each other
        push = min(abs(z), config.gate) - config.allowance
        yy, rr = float(y), max(float(r), 1e-12)
        if run_sign == sign and (not outlier or _agrees(run_y, run_r, yy, rr, config.gate)):
            run_g += push
            run_y, run_r = run_y + (yy,), run_r + (rr,)
        elif run_sign == -sign and run_g - push - 2 * config.allowance > 0:
            run_g -= push + 2 * config.allowance     # the other side: the run shrinks
            run_y, run_r = run_y + (yy,), run_r + (rr,)
        else:                                        # a new run (an outlier that disagrees
            run_sign, run_g = sign, push             # with the run starts one too)
            run_y, run_r = (yy,), (rr,)
        if run_g <= 0:
            run_sign, run_g, run_y, run_r = 0, 0.0, (), ()
        elif run_g >= config.step_threshold - 1e-9:
            # a step: the readings of the run agree with each other, not with the old offset
            offset, variance = _run_mean(run_y, run_r)
            weight, step = 1.0, True
            rate, rate_var, cov = 0.0, config.rate_sigma ** 2, 0.0   # a knock, not a trend
            run_sign, run_g, run_y, run_r = 0, 0.0, (), ()
        rejected = outlier and not step and (config.mode == "reject")
        new = replace(
            prior, offset=offset, variance=variance, t=t if t is not None else prior.t,
            readings=prior.readings + 1, outliers=prior.outliers + outlier,
            rejected=prior.rejected + rejected, steps=prior.steps + step, run_sign=run_sign,
            run_g=run_g, run_y=run_y, run_r=run_r, last_z=z, rate=rate, rate_var=rate_var,
            cov=cov)
        return new, StepResult(y=float(y), r=float(r), prior=prior.offset,
                               prior_var=prior.variance, offset=offset, variance=variance, z=z,
                               weight=weight, outlier=outlier, step=step, rejected=rejected)

    def reset(self, config: OffsetConfig, *, offset: float = 0.0,
              t: float | None = None) -> OffsetTracker:
        """Start afresh at ``offset`` (an operator's reset): the counters stay, the variance
        is the initial one, any run of outliers is forgotten."""
        t = _not_before(t, self.t)
        return replace(self, offset=float(offset), variance=config.initial_var,
                       t=t if t is not None else self.t, run_sign=0, run_g=0.0, run_y=(),
                       run_r=(), last_z=None, rate=0.0, rate_var=config.rate_sigma ** 2,
                       cov=0.0)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["run_y"], d["run_r"] = list(self.run_y), list(self.run_r)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> OffsetTracker:
        if not data:
            return cls()
        t = data.get("t")
        z = data.get("last_z")
        return cls(offset=float(data.get("offset", 0.0)),
                   variance=float(data.get("variance", 1.0)),
                   t=None if t is None else float(t), readings=int(data.get("readings", 0)),
                   outliers=int(data.get("outliers", 0)), rejected=int(data.get("rejected", 0)),
                   steps=int(data.get("steps", 0)), run_sign=int(data.get("run_sign", 0)),
                   run_g=float(data.get("run_g", 0.0)),
                   run_y=tuple(float(v) for v in data.get("run_y", ())),
                   run_r=tuple(float(v) for v in data.get("run_r", ())),
                   last_z=None if z is None else float(z),
                   rate=float(data.get("rate", 0.0)), rate_var=float(data.get("rate_var", 0.0)),
                   cov=float(data.get("cov", 0.0)))


def _not_before(t: float | None, last: float | None) -> float | None:
    """``t``, or ``last`` where ``t`` is earlier (or missing)."""
    if t is None:
        return last
    return t if last is None else max(t, last)


def _run_mean(run_y: tuple[float, ...], run_r: tuple[float, ...]) -> tuple[float, float]:
    """The precision-weighted mean of the run's observations and its variance."""
    prec = np.asarray([1.0 / v for v in run_r])
    return float(np.dot(prec, run_y) / prec.sum()), float(1.0 / prec.sum())


def _agrees(run_y: tuple[float, ...], run_r: tuple[float, ...], y: float, r: float,
            gate: float) -> bool:
    """Whether ``y`` (variance ``r``) is within ``gate`` σ of the precision-weighted mean of
    the run so far (True for an empty run)."""
    if not run_y:
        return True
    mean, var = _run_mean(run_y, run_r)
    return abs(y - mean) <= gate * math.sqrt(r + var)


def track(ys: np.ndarray | Sequence[float], rs: np.ndarray | Sequence[float] | float,
          config: OffsetConfig, *, times: np.ndarray | Sequence[float] | None = None,
          start: OffsetTracker | None = None) -> dict[str, np.ndarray]:
    """Run the tracker over a series of observations, shape (n,) each (``rs`` may be one
    number; ``times`` in seconds for ``per="second"``, default 0, 1, 2, …). Returns arrays of
    shape (n,): ``offset``, ``variance`` after each reading, ``z``, ``weight``, ``outlier``,
    ``step``."""
    y = np.asarray(ys, dtype=float)
    r = np.broadcast_to(np.asarray(rs, dtype=float), y.shape)
    t = np.arange(y.size, dtype=float) if times is None else np.asarray(times, dtype=float)
    if t.shape != y.shape:
        raise ValueError("times must have the shape of ys")
    state = start or OffsetTracker.start(config, t=None)
    out = {k: np.empty(y.size) for k in ("offset", "variance", "z", "weight")}
    flags = {k: np.zeros(y.size, dtype=bool) for k in ("outlier", "step")}
    for i in range(y.size):
        state, res = state.step(float(y[i]), float(r[i]), config, t=float(t[i]))
        out["offset"][i], out["variance"][i] = res.offset, res.variance
        out["z"][i], out["weight"][i] = res.z, res.weight
        flags["outlier"][i], flags["step"][i] = res.outlier, res.step
    return {**out, **flags}


def capped(applied: float, target: float, cap: float) -> tuple[float, bool]:
    """The applied offset after following ``target`` by at most ``cap`` (> 0) in one update,
    and whether the cap held it back."""
    if not (math.isfinite(cap) and cap > 0):
        raise ValueError(f"cap must be a finite number > 0, got {cap!r}")
    change = target - applied
    if abs(change) <= cap:
        return float(target), False
    return float(applied + math.copysign(cap, change)), True



def bounded(applied: float, target: float, *, decided: float, limit: float
            ) -> tuple[float, bool]:
    """The applied offset after following ``target`` by itself, and whether it was held back.

    It moves towards ``target`` by at most ``limit`` (> 0) in one update, and never further
    than ``limit`` from ``decided`` (the offset a person last set or accepted): beyond that a
    person decides. An applied offset that lies outside ``decided ± limit`` already (set
    before this bound existed) is never moved further out, only back towards it.

    The result lies between ``applied`` and ``target`` (both included); it is ``target``
    exactly when that is within both bounds, and then ``held`` is False.
    """
    if not (math.isfinite(limit) and limit > 0):
        raise ValueError(f"limit must be a finite number > 0, got {limit!r}")
    step, held = capped(applied, target, limit)
    lo, hi = min(decided - limit, applied), max(decided + limit, applied)
    inside = min(max(step, lo), hi)
    return float(inside), held or inside != step
