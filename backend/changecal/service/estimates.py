"""Estimates: raw readings in, the sensor offsets of the cell taken out, the change function
as it stands inverted: was a change detected, x_est, p_est, the expected error and how many
readings the tolerance asks for. A read; an attempt's start estimates in its write.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from changecal import method
from changecal import models as m
from changecal import repository as repo
from changecal import schemas as sc
from changecal.method import readings as mr
from changecal.service.caches import Fits
from changecal.service.common import Seen, combine, error_band, finite, readings_advice, require_reference
from changecal.service.offsets import Applied, applied_offsets
from changecal.service.uow import UnitOfWork


def relative_signal(session: Session, mapping: m.Mapping, s_raw: float, *,
                    sensors: dict[str, float] | None = None, field: str = "readings"
                    ) -> tuple[float, Applied]:
    """The signal relative to the mapping's reference, the cell's applied sensor offsets
    taken out (``sensors``: as read with the mapping, if it was), and those offsets."""
    _, s_ref = require_reference(mapping)
    applied = applied_offsets(session, mapping, sensors)
    return finite(s_raw - applied.offset_s - s_ref, field), applied


class Estimates:
    """Estimates from raw readings."""

    def __init__(self, uow: UnitOfWork, fits: Fits, seen: Seen) -> None:
        self.uow = uow
        self.fits = fits
        self.seen = seen

    def estimate_for(self, session: Session, mapping: m.Mapping, readings: dict[str, Any],
                     source: str = "estimate", sensors: dict[str, float] | None = None
                     ) -> tuple[sc.EstimatePublic, mr.CombinedReadings]:
        """``sensors``: the cell's applied offsets, if read with the mapping."""
        combined, s_raw = combine(mapping, readings)
        self.seen.saw(mapping, combined.values, source)  # also before the first reference exists
        p_ref, _ = require_reference(mapping)
        s, applied = relative_signal(session, mapping, s_raw, sensors=sensors)
        fn = self.fits.fitted(session, mapping)
        est = method.estimate(fn, s, noise_band=mapping.noise_band, lo=mapping.range_lo,
                              hi=mapping.range_hi,
                              error_band=error_band(mapping, max(1, combined.used),
                                                    combined.sigma_one))
        advice = readings_advice(mapping, fn, est.x_est, combined)
        return sc.EstimatePublic(
            mapping_id=mapping.id, s_raw=s_raw, s=s, change_detected=est.change_detected,
            x_est=est.x_est, p_est=p_ref + est.x_est, clamped=est.clamped,
            expected_error=est.expected_error, unit=mapping.unit,
            estimator=fn.kind, tuples_used=fn.n_tuples,
            revision=mapping.revision, tolerance=mapping.tolerance,
            readings_used=combined.used, readings_advised=advice.advised, advice=advice.message,
            ignored_channels=list(combined.ignored), **applied.public(),
        ), combined

    def estimate(self, mapping_id: int, readings: dict[str, Any]) -> sc.EstimatePublic:
        def work(session: Session) -> sc.EstimatePublic:
            # one SELECT: the mapping (its revision keys the cached fit) and its cell's offsets
            mapping, sensors = repo.mapping_with_offsets(session, mapping_id=mapping_id)
            return self.estimate_for(session, mapping, readings, sensors=sensors)[0]

        return self.uow.read(work)
