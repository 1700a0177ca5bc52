"""n-D estimates (Case 1) and the function sampled for plots (issue 15). Both reads.

The estimate: raw readings in, the signal vector relative to the reference, the fitted
``f_est⁻¹`` (``method.nd_estimate``) inverted: x_est per coordinate, clamped to the box, the
expected error per coordinate, and which fit; while there are fewer than n + 2 tuples the
estimate is the initial Jacobian's linear inverse, and the answer says so.

The function for plots: the fit is of x as a function of s; the plots want s as a function of
x (per coordinate, the others at the reference, and for n = 2 over the plane). Each sampled
``x`` is solved for ``s`` with ``f_est⁻¹(s) = x`` by Gauss-Newton steps on the fit's own
local inverse, started from its linearisation at the reference (for m > n: the solution
nearest that start). A point the iteration does not reach is null, never a made-up number.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from changecal import method
from changecal import repository as repo
from changecal import schemas as sc
from changecal.errors import Invalid
from changecal.method.nd_estimate import DIFF_STEP
from changecal.service.nd_common import (
    NdFits,
    box,
    fit_public,
    guarded,
    mapping_public,
    require_reference,
    signal_names,
    signal_vector,
    tuple_public,
)
from changecal.service.uow import UnitOfWork

#: Gauss-Newton iterations and the largest step (band units) of the forward solve.
FORWARD_ITERATIONS = 30
FORWARD_MAX_STEP = 25.0
#: A solved point counts when its inverse is within this fraction of the noise scale of x.
FORWARD_TOLERANCE = 1e-3
#: At most this many tuples in the function's answer (the first).
FUNCTION_TUPLES = 2000


def _inverse_jacobians(fit: method.NdFit, s: np.ndarray) -> np.ndarray:
    """(q, n, m) ∂x/∂s of the fit at each row of s (q, m), central differences as the fit's
    own ``inverse_jacobian``."""
    q, m = s.shape
    h = DIFF_STEP * fit.bands
    steps = np.diag(h)[None, :, :]
    probes = np.concatenate([s[:, None, :] + steps, s[:, None, :] - steps], axis=1)
    x = fit.inverse(probes.reshape(q * 2 * m, m)).reshape(q, 2 * m, -1)
    return np.transpose((x[:, :m] - x[:, m:]) / (2.0 * h)[None, :, None], (0, 2, 1))


def forward(fit: method.NdFit, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s (q, m) with ``fit.inverse(s) ≈ x`` for each row of xs (q, n), and which rows were
    solved (q,)."""
    xs = np.asarray(xs, dtype=float)
    m = len(fit.bands)
    g0 = _inverse_jacobians(fit, np.zeros((1, m)))[0]
    s = xs @ np.linalg.pinv(g0).T
    scale = fit.x_noise
    with np.errstate(all="ignore"):
        for _ in range(FORWARD_ITERATIONS):
            r = xs - fit.inverse(s)
            if not np.all(np.isfinite(r)):
                break
            if np.max(np.abs(r) / scale) < FORWARD_TOLERANCE:
                break
            ds = np.einsum("qmn,qn->qm", np.linalg.pinv(_inverse_jacobians(fit, s)), r)
            big = np.max(np.abs(ds) / fit.bands, axis=1, keepdims=True)
            ds = np.where(big > FORWARD_MAX_STEP, ds * FORWARD_MAX_STEP / np.maximum(big, 1e-300),
                          ds)
            s = s + ds
        r = xs - fit.inverse(s)
    ok = np.all(np.isfinite(s), axis=1) & np.all(np.abs(r) / scale < 10 * FORWARD_TOLERANCE,
                                                 axis=1)
    return s, ok


def _column(values: np.ndarray, ok: np.ndarray) -> list[float | None]:
    return [float(v) if good and np.isfinite(v) else None for v, good in zip(values, ok,
                                                                             strict=True)]


def _errors(fit: method.NdFit, s: np.ndarray, ok: np.ndarray) -> np.ndarray:
    out = np.full((len(s), fit.n), np.nan)
    if np.any(ok):
        out[ok] = np.atleast_2d(fit.expected_error(s[ok]))
    return out


class NdEstimates:
    """n-D estimates and the function sampled for plots."""

    def __init__(self, uow: UnitOfWork, fits: NdFits) -> None:
        self.uow = uow
        self.fits = fits

    def estimate_nd(self, mapping_id: int, readings: dict[str, Any]) -> sc.NdEstimatePublic:
        def work(session: Session) -> sc.NdEstimatePublic:
            row = repo.get_nd_mapping(session, mapping_id=mapping_id)
            combined, s_raw, ignored = signal_vector(row.signals, readings)
            pose, s_ref = require_reference(row)
            s = s_raw - s_ref
            fit, used = self.fits.fitted(session, row)
            lo, hi = box(row)
            est = method.estimate_nd(fit, s, lo, hi)
            if not np.all(np.isfinite(est.x)):
                raise Invalid("the estimate for these readings is not a number", field="readings")
            error = np.where(np.isfinite(est.expected_error), est.expected_error, hi - lo)
            tolerance = np.array([c["tolerance"] for c in row.coordinates])
            n = len(row.coordinates)
            message = None
            if fit.method == "initial":
                message = (f"{used} tuple(s), fewer than n + 2 = {n + 2}: the estimate is the "
                           "initial Jacobian's linear inverse, a guess (anything between 0 and "
                           "twice it is possible); corrective loops and found positions teach "
                           "the mapping")
            return sc.NdEstimatePublic(
                mapping_id=row.id, coordinates=[c["name"] for c in row.coordinates],
                units=[c["unit"] for c in row.coordinates], s_raw=s_raw.tolist(),
                s=s.tolist(), change_detected=est.changed, x_est=est.x.tolist(),
                p_est=(pose + est.x).tolist(), clamped=[bool(c) for c in est.clamped],
                expected_error=error.tolist(),
                within_tolerance=[bool(e <= t) for e, t in zip(error, tolerance, strict=True)],
                fit=fit_public(fit, used), message=message, revision=row.revision,
                readings_used=combined.used, ignored_channels=ignored)

        return self.uow.read(guarded(work))

    def nd_function(self, mapping_id: int, *, points: int = 41, grid: int = 21
                    ) -> sc.NdFunctionPublic:
        def work(session: Session) -> sc.NdFunctionPublic:
            row = repo.get_nd_mapping(session, mapping_id=mapping_id, include_deleted=True)
            fit, used = self.fits.fitted(session, row)
            lo, hi = box(row)
            n = len(lo)
            names = [c["name"] for c in row.coordinates]
            slices = []
            for j in range(n):
                line = np.linspace(lo[j], hi[j], points)
                xs = np.zeros((points, n))
                xs[:, j] = line
                s, ok = forward(fit, xs)
                err = _errors(fit, s, ok)
                slices.append(sc.NdSlice(
                    coordinate=names[j], x=line.tolist(),
                    signals=[_column(s[:, i], ok) for i in range(s.shape[1])],
                    expected_error=[_column(err[:, k], ok) for k in range(n)]))
            plane = None
            if n == 2:
                gx, gy = np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid)
                xx, yy = np.meshgrid(gx, gy)
                xs = np.column_stack([xx.ravel(), yy.ravel()])
                s, ok = forward(fit, xs)
                err = _errors(fit, s, ok)

                def rows(values: np.ndarray) -> list[list[float | None]]:
                    col = _column(values, ok)
                    return [col[r * grid:(r + 1) * grid] for r in range(grid)]

                plane = sc.NdGrid(x=gx.tolist(), y=gy.tolist(),
                                  signals=[rows(s[:, i]) for i in range(s.shape[1])],
                                  expected_error=[rows(err[:, k]) for k in range(n)])
            public = mapping_public(row, used)
            tuples = repo.list_nd_tuples(session, mapping_id=row.id, limit=FUNCTION_TUPLES)
            return sc.NdFunctionPublic(
                mapping_id=row.id, revision=row.revision, coordinates=public.coordinates,
                signals=public.signals, fit=fit_public(fit, used), slices=slices, grid=plane,
                tuples=[tuple_public(t) for t in tuples],
                note=("s as a function of x: each sampled x solved for the s the estimate maps "
                      "to it (Gauss-Newton on the fit's local inverse); a slice varies one "
                      "coordinate with the others at the reference; null where unsolved. "
                      f"Signals: {', '.join(signal_names(row.signals))}."))

        return self.uow.read(guarded(work, "mapping_id"))
