"""A monotone penalised spline of the change function, learned from exact and
interval-censored tuples, with its smoothing chosen from the data and their noise.

``s = f(x)`` is fitted by maximum penalised likelihood:

- ``f`` is piecewise linear in ``x`` on ``K`` equal intervals over the mapping's range and the
  tuples, monotone (its increments ``δ_k`` have one sign and never vanish), pinned to
  ``f(0) = 0``, continued linearly beyond the ends. The penalty is the squared change of the
  increment from one interval to the next (a discrete ∫ f''² dx, in the task coordinate):
  a large penalty gives a straight line through the root, a small one follows every tuple.
  Smoothness in the coordinate the part moves in assumes no sensor family.
- **Exact tuples** (a search, a guided position, an unwound loop, a measured offset) say
  ``s_i = f(x_i) + ε``, ``ε ~ N(0, σ²)`` with ``σ`` the noise of the signal.
- **Interval-censored tuples** (a confirmed estimate: "the part was within ±u of x_est") say
  only that the part was somewhere in ``[a, b] = [x_i - u_i, x_i + u_i]`` when the signal read
  ``s_i``. Their likelihood is the probability of that window given the reading,
  ``Φ((f(b) - s)/σ) - Φ((f(a) - s)/σ)`` (exact for a locally straight f and parts equally
  likely anywhere): a right guess pulls the function only when the signal it read is
  implausible for its window, so it cannot confirm the function's own error (the estimate it
  was made from) back into it, and it says as much as a window says where the noise is
  larger than the window. (The joint density of the reading and the window, which divides by
  the window's width in s, lets a flexible f map every window onto a point: the right guesses
  become points at their estimates again; that term is left out.)
- Residuals beyond ``HUBER`` σ count linearly (a spike in one reading must not bend f).
- The smoothing ``λ`` is chosen by 5-fold cross-validation of what the robot needs, the
  inverse: a left-out tuple's ``f⁻¹(s)`` against its x (exact) or its window (censored: the
  distance outside it). So it smooths as much as the noise asks and no more. (An information
  criterion, likelihood plus effective degrees of freedom, under-smooths here: the censored
  windows add almost no degrees of freedom, and the wrong guesses, the only exact tuples once
  the function is good, are the readings with the largest noise.) The same out-of-fold misses,
  kernel-local, are the knots' expected error.

Pure numpy/scipy on arrays; shapes in the docstrings. :func:`fit_smooth_spline` is the entry
point; :mod:`changecal.method.estimator` turns its result into a ``FittedFunction``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import log_ndtr

#: Intervals of the spline over the range (the penalty, not their number, sets the flexibility).
INTERVALS = 24
#: Candidate penalties, relative to the data's curvature of the likelihood (see _lambda_scale).
LAMBDA_GRID = (0.01, 0.1, 1.0, 10.0, 300.0)
#: The slope of f never falls below this fraction of the tuples' mean slope (strictly monotone).
MIN_SLOPE_FRACTION = 1e-3
#: More tuples than this are pooled first (equal-count groups of one kind, by position).
MAX_POINTS = 200
#: Residuals beyond this many σ count linearly, not squared (Huber): a spike in a single
#: reading must not bend the function.
HUBER = 2.5
#: Coverage factor of the per-knot error (≈ 9 of 10 errors inside, for a normal error).
COVERAGE = 1.645
#: Width (a fraction of the span) of the kernel that localises leave-one-out errors.
LOO_BANDWIDTH = 0.1


@dataclass(frozen=True)
class SmoothSpline:
    """The fitted ``s = f(x)`` on its nodes.

    - ``x_knots`` (m,) strictly increasing, ``s_knots`` (m,) strictly monotone, the root
      ``(0, 0)`` among them; linear beyond the ends with ``slope_left``, ``slope_right``.
    - ``knot_error`` (m,): ``COVERAGE`` × the uncertainty of the inverse at each node, x units
      (posterior spread and local leave-one-out error; 0 at the root).
    - ``lam`` the chosen relative penalty, ``cv_error`` its RMS out-of-fold miss in x.
    """

    x_knots: np.ndarray
    s_knots: np.ndarray
    slope_left: float
    slope_right: float
    knot_error: np.ndarray
    lam: float
    cv_error: float


# ----------------------------------------------------------------------------- likelihood


def _window(za: np.ndarray, zb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For za < zb (n,): log ΔΦ = log(Φ(zb) - Φ(za)), φ(za)/ΔΦ and φ(zb)/ΔΦ, computed on the
    side of 0 where the window lies (mirrored when it lies above 0, φ being even), finite
    however far outside the window the signal is."""
    flip = za > 0.0
    lo = np.where(flip, -zb, za)
    hi = np.where(flip, -za, zb)
    log_hi, log_lo = log_ndtr(hi), log_ndtr(lo)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        log_p = log_hi + np.log1p(-np.exp(np.minimum(log_lo - log_hi, -1e-300)))
        at_hi = np.exp(-0.5 * hi * hi - 0.5 * math.log(2.0 * math.pi) - log_p)
        at_lo = np.exp(-0.5 * lo * lo - 0.5 * math.log(2.0 * math.pi) - log_p)
    at_hi = np.where(np.isfinite(at_hi), at_hi, 0.0)
    at_lo = np.where(np.isfinite(at_lo), at_lo, 0.0)
    return log_p, np.where(flip, at_hi, at_lo), np.where(flip, at_lo, at_hi)


@dataclass
class _Data:
    """Tuples for the increasing fit: exact (xe, se, we) (n_e,), censored windows [a, b] with
    signals sc and weights wc (n_c,)."""

    xe: np.ndarray
    se: np.ndarray
    we: np.ndarray
    a: np.ndarray
    b: np.ndarray
    sc: np.ndarray
    wc: np.ndarray

    @property
    def weight(self) -> float:
        return float(np.sum(self.we) + np.sum(self.wc))


@dataclass
class _Model:
    """Design rows for the data: f(xe) = E δ, f(a) = Ra δ, f(b) = Rb δ; penalty P (K, K)."""

    e: np.ndarray
    ra: np.ndarray
    rb: np.ndarray
    p: np.ndarray


def _terms(delta: np.ndarray, m: _Model, d: _Data, sigma: float, we: np.ndarray,
           wc: np.ndarray, full: bool = True
           ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """B problems on the same tuples, told apart by their weights ``we`` (B, n_e) and ``wc``
    (B, n_c) (0: left out): at ``delta`` (B, K), the data term (negative log-likelihood) (B,)
    and, with ``full``, its gradient (B, K) and a positive semi-definite curvature (B, K, K)
    (Huber's weights for points; for windows the Hessian of -log ΔΦ, damped where a spike is
    clipped)."""
    total = np.zeros(len(delta))
    grad = np.zeros_like(delta) if full else None
    hess = np.zeros((*delta.shape, delta.shape[1])) if full else None
    if len(d.xe):
        r = (delta @ m.e.T - d.se) / sigma
        big = np.abs(r) > HUBER
        total += np.sum(we * np.where(big, HUBER * np.abs(r) - 0.5 * HUBER**2, 0.5 * r * r),
                        axis=1)
        if full:
            grad += (we * np.clip(r, -HUBER, HUBER) / sigma) @ m.e
            curv = we * np.where(big, HUBER / np.maximum(np.abs(r), 1e-300), 1.0) / sigma**2
            hess += np.swapaxes(m.e[None] * curv[:, :, None], 1, 2) @ m.e
    if len(d.sc):
        za = (delta @ m.ra.T - d.sc) / sigma
        zb = (delta @ m.rb.T - d.sc) / sigma
        # a signal more than HUBER σ outside its window (a spike) pulls no harder than there:
        # beyond, the term continues linearly along the window's shift (as Huber's does)
        shift = np.maximum(za - HUBER, 0.0) - np.maximum(-zb - HUBER, 0.0)
        za, zb = za - shift, zb - shift
        log_p, pdf_a, pdf_b = _window(za, zb)
        slope = pdf_a - pdf_b  # d(-log ΔΦ) / d(shift) at the clipped window
        total += np.sum(np.where(wc > 0, wc * (-log_p + shift * slope), 0.0), axis=1)
        if full:
            # the clipped end stays put, so the continuation's slope varies with the free end
            d_slope = np.where(shift > 0, -pdf_a * pdf_b + zb * pdf_b + pdf_b**2,
                               -za * pdf_a + pdf_a**2 - pdf_a * pdf_b)
            moved = np.abs(shift) * d_slope
            grad += (wc * (pdf_a - moved) / sigma) @ m.ra + (wc * (moved - pdf_b) / sigma) @ m.rb
            damp = wc * np.where(shift != 0.0, HUBER / (HUBER + np.abs(shift)), 1.0) / sigma**2
            h_aa = damp * np.maximum(-za * pdf_a + pdf_a**2, 0.0)
            h_bb = damp * np.maximum(zb * pdf_b + pdf_b**2, 0.0)
            bound = np.sqrt(h_aa * h_bb)  # |h_ab| <= sqrt(h_aa h_bb) keeps it PSD
            h_ab = np.clip(-damp * pdf_a * pdf_b, -bound, bound)
            # Raᵀ Haa Ra + Rbᵀ Hbb Rb + Raᵀ Hab Rb + Rbᵀ Hab Ra, as two products
            rows_a = m.ra[None] * h_aa[:, :, None] + m.rb[None] * h_ab[:, :, None]
            rows_b = m.rb[None] * h_bb[:, :, None] + m.ra[None] * h_ab[:, :, None]
            hess += np.swapaxes(rows_a, 1, 2) @ m.ra + np.swapaxes(rows_b, 1, 2) @ m.rb
    return total, grad, hess


# ----------------------------------------------------------------------------- the basis


def _design(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """A (n, K): f(x) = A @ δ with δ the increments over the K intervals of t, f(0) = 0; the
    outer columns continue linearly beyond the ends."""
    h = np.diff(t)
    lo = np.zeros(len(h))
    hi = np.ones(len(h))
    lo[0], hi[-1] = -np.inf, np.inf

    def shares(v: np.ndarray) -> np.ndarray:
        return np.clip((v[:, None] - t[None, :-1]) / h[None, :], lo[None, :], hi[None, :])

    return shares(np.asarray(x, float)) - shares(np.zeros(1))


def _penalty(k: int) -> np.ndarray:
    """P (K, K): Σ (δ_{k+1} - δ_k)²; equal intervals, so this is the discrete ∫ f''² dx."""
    if k < 2:
        return np.zeros((k, k))
    d = np.diff(np.eye(k), axis=0)
    return d.T @ d


# ----------------------------------------------------------------------------- the fit


def _solve(m: _Model, lam: np.ndarray, d: _Data, sigma: float, lower: np.ndarray,
           start: np.ndarray, we: np.ndarray, wc: np.ndarray, max_steps: int = 60
           ) -> np.ndarray:
    """δ (B, K) of B problems (penalties ``lam`` (B,), weights ``we`` (B, n_e), ``wc``
    (B, n_c), starts (B, K)), each minimising data term + λ/2 δᵀPδ with δ >= lower (K,):
    projected Newton steps on the PSD curvature with a backtracking line search on the true
    objective (where no length of the Newton step descends, the diagonally scaled gradient),
    each problem stopping on its own (converged, or no descent left)."""

    def objective(delta: np.ndarray, rows: np.ndarray, full: bool = True
                  ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        value, grad, hess = _terms(delta, m, d, sigma, we[rows], wc[rows], full=full)
        pd = delta @ m.p
        value = value + 0.5 * lam[rows] * np.sum(delta * pd, axis=1)
        if not full:
            return value, None, None
        assert grad is not None and hess is not None
        return value, grad + lam[rows, None] * pd, hess + lam[rows, None, None] * m.p

    eye = np.eye(len(lower))
    delta = np.maximum(start, lower)
    rows = np.arange(len(delta))  # the problems still stepping
    value, grad, hess = objective(delta, rows)
    for _ in range(max_steps):
        assert grad is not None and hess is not None
        x = delta[rows]
        ridge = 1e-9 * np.maximum(np.trace(hess, axis1=1, axis2=2), 1e-300)
        hess = hess + eye * ridge[:, None, None]
        free = ~((x <= lower * (1.0 + 1e-9)) & (grad > 0))
        g = np.where(free, grad, 0.0)
        h_free = np.where(free[:, :, None] & free[:, None, :], hess, 0.0) + eye * ~free[:, :, None]
        scaled = -grad / np.maximum(np.diagonal(hess, axis1=1, axis2=2), 1e-300)
        try:
            newton = -np.linalg.solve(h_free, g[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            newton = np.where(free, scaled, 0.0)
        moved = np.zeros(len(rows), dtype=bool)
        new, new_value = x.copy(), value.copy()
        for direction in (newton, scaled):
            t_step = np.ones(len(rows))
            while True:
                search = np.flatnonzero(~moved & (t_step > 1e-10))
                if not len(search):
                    break
                trial = np.maximum(x[search] + t_step[search, None] * direction[search], lower)
                tv = objective(trial, rows[search], full=False)[0]
                ok = tv <= value[search] + 1e-4 * np.sum(grad[search] * (trial - x[search]),
                                                         axis=1)
                hit = search[ok]
                new[hit], new_value[hit] = trial[ok], tv[ok]
                moved[hit] = True
                t_step[search[~ok]] *= 0.5
            if moved.all():
                break
        delta[rows] = new
        going = moved & (value - new_value > 1e-7 * (1.0 + np.abs(new_value)))
        rows = rows[going]
        if not len(rows):
            break
        value, grad, hess = objective(delta[rows], rows)
    return delta


def pooled(
    x: np.ndarray, values: tuple[np.ndarray, ...], w: np.ndarray, groups: int,
    order: np.ndarray | None = None,
) -> tuple[np.ndarray, tuple[np.ndarray, ...], np.ndarray]:
    """Weighted means of x and of each of ``values`` (n,) over ``groups`` equal-count groups
    of the tuples sorted by x (``order``: the sorting permutation, if known), and the groups'
    summed weights; unchanged when n <= groups."""
    if len(x) <= groups:
        return x, values, w
    if order is None:
        order = np.argsort(x, kind="stable")
    starts = np.linspace(0, len(x), groups, endpoint=False).astype(int)
    ws = w[order]
    total = np.add.reduceat(ws, starts)
    safe = np.where(total > 0, total, 1.0)

    def mean(v: np.ndarray) -> np.ndarray:
        return np.add.reduceat(ws * v[order], starts) / safe

    return mean(x), tuple(mean(v) for v in values), total


def fit_smooth_spline(
    x: np.ndarray, s: np.ndarray, w: np.ndarray, u: np.ndarray, *, increasing: bool,
    noise_sigma: float, domain: tuple[float, float] | None = None,
    guess: tuple[np.ndarray, np.ndarray] | None = None,
) -> SmoothSpline | None:
    """Fit ``s = f(x)`` to tuples x, s, weights w, uncertainties u (n,), see the module text.

    ``u_i = 0``: x_i is exact; ``u_i > 0``: the part was within ``[x_i - u_i, x_i + u_i]``.
    ``increasing``: the direction of the change function. ``noise_sigma`` (> 0): the standard
    deviation of one tuple's signal. ``domain``: the range the function is used over (the
    nodes span it and the tuples). ``guess``: knots (x (k,), s (k,)) of a monotone curve
    near the answer (the interpolating fit of the same tuples), a start for the solver where it
    is closer than a straight line; the optimum does not depend on it (the problem is convex),
    only how many Newton steps reach it.

    Returns None when there is nothing to fit: fewer than 2 tuples with weight, or no spread.
    """
    keep = w > 0
    x, s, w, u = x[keep], s[keep], w[keep], u[keep]
    if len(x) < 2 or not np.any(s != 0.0) or not (noise_sigma > 0):
        return None
    lo, hi = span_of(x, u, domain)
    x_unit = max(abs(lo), abs(hi))
    s_unit = float(np.max(np.abs(s)))
    if not (x_unit > 0 and s_unit > 0 and math.isfinite(x_unit * s_unit)):
        return None
    sign = 1.0 if increasing else -1.0
    with np.errstate(all="ignore"):
        unit_guess = None if guess is None else (np.asarray(guess[0], float) / x_unit,
                                                 sign * np.asarray(guess[1], float) / s_unit)
        unit = _fit_unit(x / x_unit, sign * s / s_unit, w / w.max(), u / x_unit,
                         lo / x_unit, hi / x_unit, noise_sigma / s_unit, unit_guess)
    out = SmoothSpline(
        x_knots=unit.x_knots * x_unit, s_knots=sign * unit.s_knots * s_unit,
        slope_left=sign * unit.slope_left * s_unit / x_unit,
        slope_right=sign * unit.slope_right * s_unit / x_unit,
        knot_error=unit.knot_error * x_unit, lam=unit.lam, cv_error=unit.cv_error * x_unit)
    values = np.concatenate([out.x_knots, out.s_knots, out.knot_error,
                             [out.slope_left, out.slope_right, out.cv_error]])
    return out if np.all(np.isfinite(values)) else None


def span_of(x: np.ndarray, u: np.ndarray, domain: tuple[float, float] | None
            ) -> tuple[float, float]:
    """The x span a fit works over: the tuples (with their windows), the domain and the root."""
    lo, hi = float(np.min(x - u)), float(np.max(x + u))
    if domain is not None:
        lo, hi = min(lo, domain[0]), max(hi, domain[1])
    return min(lo, 0.0), max(hi, 0.0)


def _fit_unit(x: np.ndarray, s: np.ndarray, w: np.ndarray, u: np.ndarray, lo: float, hi: float,
              sigma: float, guess: tuple[np.ndarray, np.ndarray] | None = None
              ) -> SmoothSpline:
    """:func:`fit_smooth_spline` on tuples scaled to the unit span, increasing."""
    exact = u <= 0.0
    xe, (se,), we = pooled(x[exact], (s[exact],), w[exact], MAX_POINTS)
    xc, (sc, uc), wc = pooled(x[~exact], (s[~exact], u[~exact]), w[~exact], MAX_POINTS)
    d = _Data(xe, se, we, xc - uc, xc + uc, sc, wc)
    t = np.linspace(lo, hi, INTERVALS + 1)
    t[np.abs(t) < 1e-6 * (hi - lo)] = 0.0  # an end at the root (or a hair beside it) is the root
    h = float(t[1] - t[0])
    m = _Model(_design(xe, t), _design(d.a, t), _design(d.b, t), _penalty(INTERVALS))
    # the least-squares line through the root on every tuple's centre: a start and a scale
    xs_all, ss_all, ww_all = (np.concatenate(p) for p in ((xe, xc), (se, sc), (we, wc)))
    slope = float(np.sum(ww_all * xs_all * ss_all) / max(np.sum(ww_all * xs_all**2), 1e-300))
    mean_slope = max(abs(slope), float(np.ptp(ss_all)) / max(float(np.ptp(xs_all)), 1e-12), 1e-12)
    lower = np.full(INTERVALS, MIN_SLOPE_FRACTION * mean_slope * h)
    delta = np.full(INTERVALS, max(slope, mean_slope * 0.1) * h)
    _, _, h0 = _terms(delta[None], m, d, sigma, d.we[None], d.wc[None])
    assert h0 is not None
    tp = float(np.trace(m.p))
    lam_scale = float(np.trace(h0[0]) / tp) if tp > 0 else 1.0
    # every λ from the same start, together (the problem is convex: one optimum each)
    rels = np.array(LAMBDA_GRID, dtype=float)
    b = len(rels)
    we, wc = np.repeat(d.we[None], b, axis=0), np.repeat(d.wc[None], b, axis=0)
    starts = np.repeat(delta[None], b, axis=0)
    if guess is not None and len(guess[0]) >= 2:
        # each λ from the straight line or the guess on the nodes, whichever is lower there
        near = np.maximum(np.diff(np.interp(t, guess[0], guess[1])), lower)
        both = np.concatenate([starts, np.repeat(near[None], b, axis=0)])
        lam2 = np.tile(rels * lam_scale, 2)
        value = _terms(both, m, d, sigma, np.tile(we, (2, 1)), np.tile(wc, (2, 1)),
                       full=False)[0] + 0.5 * lam2 * np.sum(both * (both @ m.p), axis=1)
        starts = np.where((value[b:] < value[:b])[:, None], both[b:], starts)
    deltas = _solve(m, rels * lam_scale, d, sigma, lower, starts, we, wc)
    fits = {float(rel): fit for rel, fit in zip(rels, deltas, strict=True)}
    scores, misses = _cv_scores(fits, t, m, d, sigma, lower, lam_scale)
    rel = choose_lambda(scores, {r: ww_all * misses[r] ** 2 for r in scores}, LAMBDA_RULE)
    delta = fits[rel]
    x_nodes, s_nodes = t, _design(t, t) @ delta
    if not np.any(t == 0.0):  # the root is a knot
        at = int(np.searchsorted(t, 0.0))
        x_nodes, s_nodes = np.insert(t, at, 0.0), np.insert(s_nodes, at, 0.0)
    # the out-of-fold misses in x, kernel-local: honest by construction
    err = COVERAGE * np.sqrt(local_mean(x_nodes, xs_all, misses[rel] ** 2, ww_all,
                                        LOO_BANDWIDTH * (hi - lo)))
    err[x_nodes == 0.0] = 0.0
    s_nodes[x_nodes == 0.0] = 0.0
    return SmoothSpline(
        x_knots=x_nodes, s_knots=s_nodes, slope_left=float(delta[0] / h),
        slope_right=float(delta[-1] / h), knot_error=err, lam=float(rel),
        cv_error=math.sqrt(scores[rel] / max(d.weight, 1e-300)))


#: Folds of the cross-validation that chooses λ (and of "auto"'s choice of the kind).
FOLDS = 5

#: How λ is chosen from the cross-validated misses: "min", the smallest error; "one_se", the
#: smoothest λ whose error exceeds the smallest by at most one standard error of the
#: difference (paired over the tuples: the usual guard against following the noise).
LAMBDA_RULE = "min"


def choose_lambda(scores: dict[float, float], contributions: dict[float, np.ndarray],
                  rule: str = "min") -> float:
    """The relative penalty chosen from each one's CV score (the sum of ``contributions``,
    one (n,) array per penalty: a tuple's weighted squared miss)."""
    best = min(scores, key=lambda r: (scores[r], -r))
    if rule == "min":
        return best
    if rule != "one_se":
        raise ValueError(f"unknown rule {rule!r}")
    for rel in sorted(scores, reverse=True):
        if rel <= best:
            break
        d = contributions[rel] - contributions[best]
        if len(d) > 1 and float(d.sum()) <= math.sqrt(len(d) * float(np.var(d, ddof=1))):
            return rel
    return best


def fold_of(x: np.ndarray, folds: int = FOLDS) -> np.ndarray:
    """The fold (n,) of each tuple: every ``folds``-th tuple in x order (fewer tuples: one
    each)."""
    n = len(x)
    out = np.empty(n, dtype=int)
    out[np.argsort(x, kind="stable")] = np.arange(n) % max(1, min(folds, n))
    return out


def cv_miss(pred: np.ndarray, x: np.ndarray, u: np.ndarray, span: float) -> np.ndarray:
    """How far a prediction misses a left-out tuple (n,): its distance to x (exact) or to the
    window x ± u (censored, 0 inside), capped at a tenth of the span (one wild extrapolation
    must not decide a choice)."""
    return np.minimum(np.maximum(np.abs(pred - x) - u, 0.0), 0.1 * span)


def _cv_scores(fits: dict[float, np.ndarray], t: np.ndarray, m: _Model, d: _Data,
               sigma: float, lower: np.ndarray, lam_scale: float
               ) -> tuple[dict[float, float], dict[float, np.ndarray]]:
    """Each λ's weighted sum of squared out-of-fold misses in x (:func:`cv_miss`) and the
    misses (exact tuples first, then windows). A fold's fit starts from the full fit; all
    λ × folds are solved together (a fold's tuples weigh 0 in its own problem)."""
    centre, half = np.concatenate([d.xe, 0.5 * (d.a + d.b)]), np.concatenate(
        [np.zeros(len(d.xe)), 0.5 * (d.b - d.a)])
    s_all, w_all = np.concatenate([d.se, d.sc]), np.concatenate([d.we, d.wc])
    n_e = len(d.xe)
    folds = fold_of(centre)
    fold_ids = np.unique(folds)
    rels = list(fits)
    pairs = [(rel, f) for rel in rels for f in fold_ids]
    out = np.array([folds != f for _, f in pairs])
    deltas = _solve(m, np.array([rel * lam_scale for rel, _ in pairs]), d, sigma, lower,
                    np.array([fits[rel] for rel, _ in pairs]), d.we * out[:, :n_e],
                    d.wc * out[:, n_e:], max_steps=3)
    nodes = deltas @ _design(t, t).T
    h = float(t[1] - t[0])
    miss = {rel: np.zeros(len(centre)) for rel in rels}
    for (rel, f), delta, node in zip(pairs, deltas, nodes, strict=True):
        test = folds == f
        s = s_all[test]
        pred = np.interp(s, node, t)
        pred = np.where(s < node[0], t[0] + (s - node[0]) * h / delta[0], pred)
        pred = np.where(s > node[-1], t[-1] + (s - node[-1]) * h / delta[-1], pred)
        miss[rel][test] = cv_miss(pred, centre[test], half[test], float(t[-1] - t[0]))
    scores = {rel: float(np.sum(w_all * miss[rel] ** 2)) for rel in rels}
    return scores, miss


def local_mean(at: np.ndarray, x: np.ndarray, values: np.ndarray, w: np.ndarray, width: float,
               prior: float = 1.0) -> np.ndarray:
    """Kernel-local weighted mean (m,) of ``values`` (n,) at x (n,) around each point of
    ``at`` (m,) (Gaussian kernel of ``width``), with the global mean as a prior of ``prior``
    tuples' weight."""
    kernel = w[None, :] * np.exp(-0.5 * ((at[:, None] - x[None, :]) / max(width, 1e-300)) ** 2)
    mean = float(np.sum(w * values) / max(float(np.sum(w)), 1e-300))
    return (kernel @ values + prior * mean) / (kernel.sum(axis=1) + prior)
