"""The pure method core of ChangeCal: signal expressions, the change-function estimator and the
state machines of the estimate attempt (Case 1) and the corrective loop (Case 2), and their n-D
forms (``nd_estimate``, ``broyden``, ``nd_unwinding``: n coordinates, m >= n signals).

Only the standard library, numpy and scipy are used here; persistence and the API live elsewhere.
"""

from .attempt import (
    SOURCE_WEIGHTS,
    TERMINAL,
    Attempt,
    AttemptState,
    Guidance,
    TupleSource,
    cancel,
    check,
    confirm,
    guided,
    reject,
    report_position,
    source_weight,
    start_attempt,
)
from .broyden import BroydenLoop, NdLoopConfig, NdLoopState, NdLoopStep
from .errors import TransitionError
from .estimator import fit
from .expression import ExpressionError, ReadingsError, SignalExpression, parse_expression
from .function import ESTIMATOR_KINDS, FITTED_KINDS, EstimatorKind, FittedFunction
from .invariants import outside_range
from .knots import prepare_knots
from .loop import (
    LoopConfig,
    LoopState,
    LoopStatus,
    LoopStep,
    abort,
    moves_used,
    observe,
    start_loop,
)
from .nd_estimate import NdEstimate, NdFit, estimate_nd, fit_nd, jacobian_nd
from .nd_unwinding import NdUnwinding, unwind_nd
from .readout import (
    NOISE_BAND_SHARE_WARN,
    BandCoverage,
    Estimate,
    MeasuredOffset,
    band_coverage,
    change_detected,
    estimate,
    expected_error_in_range,
    offset_at_reference,
    sample,
)
from .unwinding import DroppedTuple, Unwinding, residual_reach, unwind

__all__ = [
    "DroppedTuple",
    "ESTIMATOR_KINDS",
    "FITTED_KINDS",
    "NOISE_BAND_SHARE_WARN",
    "SOURCE_WEIGHTS",
    "TERMINAL",
    "Attempt",
    "BroydenLoop",
    "AttemptState",
    "BandCoverage",
    "Estimate",
    "MeasuredOffset",
    "EstimatorKind",
    "ExpressionError",
    "FittedFunction",
    "Guidance",
    "LoopConfig",
    "LoopState",
    "LoopStatus",
    "LoopStep",
    "NdEstimate",
    "NdFit",
    "NdLoopConfig",
    "NdLoopState",
    "NdLoopStep",
    "NdUnwinding",
    "ReadingsError",
    "SignalExpression",
    "TransitionError",
    "TupleSource",
    "Unwinding",
    "abort",
    "band_coverage",
    "cancel",
    "change_detected",
    "check",
    "confirm",
    "estimate",
    "estimate_nd",
    "expected_error_in_range",
    "fit",
    "fit_nd",
    "guided",
    "jacobian_nd",
    "moves_used",
    "observe",
    "offset_at_reference",
    "outside_range",
    "parse_expression",
    "prepare_knots",
    "reject",
    "report_position",
    "residual_reach",
    "sample",
    "source_weight",
    "start_attempt",
    "start_loop",
    "unwind",
    "unwind_nd",
]
