"""What the n-D domains share (issue 15): a mapping's signal vector from raw readings, its
configuration as the method core takes it (bands, the box, the initial Jacobian), the checks
of a configuration, the public views, and the fitted estimate of its tuples cached by
revision (``NdFits``: fitted in a read, never under a write's lock, as ``caches.Fits``).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from typing import Any, TypeVar

import numpy as np
from sqlalchemy.orm import Session

from changecal import method
from changecal import models_nd as nd
from changecal import repository as repo
from changecal import schemas as sc
from changecal.errors import Conflict, Invalid
from changecal.method import readings as mr
from changecal.method.nd_estimate import default_x_noise
from changecal.service.common import expression
from changecal.service.uow import RefitFirst, UnitOfWork, refit_outside

T = TypeVar("T")


def bands(row: nd.NdMapping) -> np.ndarray:
    return np.array([float(s["noise_band"]) for s in row.signals])


def box(row: nd.NdMapping) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([float(c["range_lo"]) for c in row.coordinates]),
            np.array([float(c["range_hi"]) for c in row.coordinates]))


def jacobian0(row: nd.NdMapping) -> np.ndarray:
    return np.array(row.initial_jacobian, dtype=float)


def default_jacobian(n: int, m: int) -> list[list[float]]:
    """1 on the diagonal, 0 elsewhere (m rows of n): the bisecting line of each pair."""
    return [[1.0 if i == j else 0.0 for j in range(n)] for i in range(m)]


def signal_names(signals: Sequence[dict[str, Any]]) -> list[str]:
    return [s.get("name") or f"s{i + 1}" for i, s in enumerate(signals)]


def channels_of(signals: Sequence[dict[str, Any]]) -> list[str]:
    return sorted({c for s in signals for c in expression(s["expression"]).channels})


def check_config(coordinates: list[dict[str, Any]], signals: list[dict[str, Any]],
                 jacobian: list[list[float]]) -> list[dict[str, Any]]:
    """The checks across fields (each coordinate's own are in its schema): m >= n, names
    unique, the Jacobian m x n and seeing every coordinate. Returns the coordinates with their
    tolerances (derived where none was set)."""
    n, m = len(coordinates), len(signals)
    if m < n:
        raise Invalid(f"a mapping of {n} coordinates needs at least {n} signals, got {m}",
                      field="signals")
    for what, items in (("coordinates", coordinates), ("signals", signals)):
        names = [c.get("name") for c in items if c.get("name")]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise Invalid(f"the name '{name}' is given twice", field=f"{what}.{i}.name")
    if len(jacobian) != m or any(len(r) != n for r in jacobian):
        raise Invalid(f"initial_jacobian must have one row per signal ({m}) of one number per "
                      f"coordinate ({n})", field="initial_jacobian")
    j = np.array(jacobian, dtype=float)
    b = np.array([s["noise_band"] for s in signals], dtype=float)
    if np.linalg.matrix_rank(j / b[:, None]) < n:
        raise Invalid("initial_jacobian does not see every coordinate (its rank is below "
                      f"{n}): some move would change no signal", field="initial_jacobian")
    extent = default_x_noise(j, b)
    out = []
    for i, c in enumerate(coordinates):
        c = dict(c)
        span = float(c["range_hi"]) - float(c["range_lo"])
        if c.get("tolerance") is None or c.get("tolerance_source") == "derived":
            c["tolerance"] = float(min(max(extent[i], 1e-9), span))
            c["tolerance_source"] = "derived"
        else:
            c["tolerance_source"] = "set"
        out.append(c)
    return out


def signal_vector(signals: Sequence[dict[str, Any]], readings: dict[str, Any],
                  field: str = "readings") -> tuple[mr.CombinedReadings, np.ndarray, list[str]]:
    """Each channel's readings combined robustly, the raw signal vector (m,) of the combined
    values, and the channels sent that no signal reads (ignored). A missing channel is a 422
    naming it."""
    wanted = set(channels_of(signals))
    ignored = sorted(k for k in readings if k not in wanted)
    for ch in sorted(wanted):
        if ch not in readings:
            raise Invalid(f"missing channel '{ch}' (this mapping reads "
                          f"{', '.join(sorted(wanted))})", field=f"{field}.{ch}")
    try:
        combined = mr.combine_readings({k: v for k, v in readings.items() if k in wanted})
    except ValueError as exc:
        raise Invalid(str(exc), field=field) from None
    values = []
    for sig in signals:
        expr = expression(sig["expression"])
        try:
            values.append(expr.evaluate({c: combined.values[c] for c in expr.channels}))
        except method.ReadingsError as exc:
            raise Invalid(exc.message, field=f"{field}.{exc.channel}" if exc.channel
                          else field) from None
    s = np.array(values, dtype=float)
    if not np.all(np.isfinite(s)):
        raise Invalid(f"{field}: a signal is not a finite number", field=field)
    return combined, s, ignored


def require_reference(row: nd.NdMapping) -> tuple[np.ndarray, np.ndarray]:
    """(pose (n,), s_ref (m,)) of the mapping's reference, a 409 when it has none."""
    if not row.reference:
        raise Conflict(f"n-D mapping '{row.name}' has no reference yet: record it first "
                       f"(POST /api/v1/nd-mappings/{row.id}/reference)")
    return (np.array(row.reference["pose"], dtype=float),
            np.array(row.reference["s_ref"], dtype=float))


@contextmanager
def numerics(field: str = "readings") -> Iterator[None]:
    """A computation the numbers given make impossible (an overflow, a singular system) is a
    422 naming what was given, never a 500."""
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            yield
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise Invalid(f"these numbers leave the estimate undefined ({exc})", field=field) from None


def guarded(work: Callable[..., T], field: str = "readings") -> Callable[..., T]:
    """``work`` under :func:`numerics`."""
    def run(*args: Any) -> T:
        with numerics(field):
            return work(*args)

    return run


def finite_list(values: Any, field: str) -> list[float]:
    out = [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]
    if not all(math.isfinite(v) for v in out):
        raise Invalid(f"{field}: the result is not a finite number", field=field)
    return out


def tuple_public(t: nd.NdTuple) -> sc.NdTuplePublic:
    return sc.NdTuplePublic(id=t.id, mapping_id=t.mapping_id, x=list(t.x), s=list(t.s),
                            source=t.source, loop_id=t.loop_id, note=t.note, active=t.active,
                            created_at=t.created_at, actor=t.actor)


def fit_public(fit: method.NdFit, used: int) -> sc.NdFitPublic:
    needed = fit.n + 2
    rms = None if fit.method == "initial" else [float(v) for v in fit.cv_rms]
    return sc.NdFitPublic(method=fit.method, parameter=fit.parameter, reason=fit.reason,
                          tuples_used=used, tuples_needed=needed, enough_tuples=used >= needed,
                          cv_rms=rms)


def mapping_public(row: nd.NdMapping, active: int) -> sc.NdMappingPublic:
    names = signal_names(row.signals)
    ref = row.reference
    return sc.NdMappingPublic(
        id=row.id, name=row.name, description=row.description, task_frame=row.task_frame,
        cell=row.cell, n=len(row.coordinates), m=len(row.signals),
        coordinates=[sc.NdCoordinatePublic(**c) for c in row.coordinates],
        signals=[sc.NdSignalPublic(name=names[i], expression=s["expression"], unit=s["unit"],
                                   noise_band=s["noise_band"],
                                   channels=list(expression(s["expression"]).channels))
                 for i, s in enumerate(row.signals)],
        initial_jacobian=row.initial_jacobian, motion_alters_signal=row.motion_alters_signal,
        case="corrective_loop" if row.motion_alters_signal else "estimate",
        max_loop_steps=row.max_loop_steps, channels=channels_of(row.signals),
        reference=sc.NdReferencePublic(**ref) if ref else None, revision=row.revision,
        active_tuples=active, created_at=row.created_at, updated_at=row.updated_at,
        deleted_at=row.deleted_at)


class NdFits:
    """The fitted estimate of each n-D mapping, by revision, in this process. A write that
    finds none for the revision it read raises ``RefitFirst`` (the fit is made in a read, then
    the write runs again), so that cross-validation never runs under the write lock."""

    def __init__(self, uow: UnitOfWork) -> None:
        self.uow = uow
        self._lock = threading.Lock()
        self._fits: dict[int, tuple[int, method.NdFit, int]] = {}

    def _fit(self, session: Session, row: nd.NdMapping) -> tuple[method.NdFit, int]:
        tuples = repo.active_nd_tuples(session, mapping_id=row.id)
        n, m = len(row.coordinates), len(row.signals)
        xs = [t.x for t in tuples if len(t.x) == n and len(t.s) == m]
        ss = [t.s for t in tuples if len(t.x) == n and len(t.s) == m]
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                fit = method.fit_nd(np.array(xs, dtype=float).reshape(-1, n),
                                    np.array(ss, dtype=float).reshape(-1, m), bands(row),
                                    jacobian0(row))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            # tuples whose numbers the fit cannot take: the initial guess, and why
            fit = method.fit_nd(np.zeros((0, n)), np.zeros((0, m)), bands(row), jacobian0(row))
            return replace(fit, reason=f"the tuples could not be fitted ({exc}): the initial "
                                       "Jacobian's linear inverse"), 0
        return fit, len(xs)

    def fitted(self, session: Session, row: nd.NdMapping) -> tuple[method.NdFit, int]:
        """The fit of the mapping as it stands (revision) and the tuples it used."""
        with self._lock:
            hit = self._fits.get(row.id)
        if hit is not None and hit[0] == row.revision:
            return hit[1], hit[2]
        if refit_outside(session):
            mapping_id = row.id
            raise RefitFirst(lambda: self.warm(mapping_id))
        fit, used = self._fit(session, row)
        with self._lock:
            self._fits[row.id] = (row.revision, fit, used)
        return fit, used

    def warm(self, mapping_id: int) -> None:
        def work(session: Session) -> None:
            row = repo.get_nd_mapping(session, mapping_id=mapping_id, include_deleted=True)
            fit, used = self._fit(session, row)
            with self._lock:
                self._fits[row.id] = (row.revision, fit, used)

        self.uow.read(work)
