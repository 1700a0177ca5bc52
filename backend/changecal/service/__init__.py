"""The calibration service: every operation the API offers, one transaction each.

Routes only translate HTTP; the service does the work, with the method core
(``changecal.method``) for all numerics and ``repository`` for all queries. It is one module per
domain, each owning its operations and their transactions, on one unit of work
(``service.uow``: the transaction, the idempotent replay of a retried ``Idempotency-Key``, the
event-log entry, the notice to the live streams):

==================  =========================================================================
``uow``             transactions, idempotency, events, notices
``caches``          the fitted change functions (``FunctionCache``) and tuple columns
``common``          a mapping's signal from readings, its noise, the fit, shared checks
``offsets``         a cell's sensor offsets as the other domains read them
``episodes``        a drift episode's log and public view; ``learning``: storing tuples
``sensor_effects``  what a sensor's offset change does to the mappings that read it
``sensors``         the sensors of a cell: reference readings, reset, undo
``drift_monitor``   residuals of learned tuples, drift episodes and the drift policy
``drift``           drift episodes as people decide them; the reference check
``estimates``       estimates; ``attempts``: Case 1; ``loops``: Case 2 (corrective loops)
``mappings``        mappings and their references
``tuples``          tuples and the change function as of a time
``history``         the event log and statistics; ``tokens``: API tokens
``nd_*``            mappings of several coordinates: ``nd_common`` (signal vectors, fits),
                    ``nd_mappings``, ``nd_estimates`` (and slices), ``nd_loops`` (Broyden)
==================  =========================================================================

``CalibrationService`` builds the domain objects, each receiving the unit of work, the caches
and the other domains it needs through its constructor (a domain never imports this package or
a domain above it), and offers their operations under one name each (``svc.create_mapping``
is ``svc.mappings.create_mapping``): the routes, the command line and the tests call those.
"""

from __future__ import annotations

from changecal.config import Settings
from changecal.db import Database
from changecal.events import Notifier
from changecal.service.attempts import Attempts
from changecal.service.caches import Fits, FunctionCache, TupleColumnsCache
from changecal.service.common import Seen
from changecal.service.drift import Drift
from changecal.service.drift_monitor import DriftMonitor
from changecal.service.estimates import Estimates
from changecal.service.history import History
from changecal.service.loops import Loops
from changecal.service.mappings import Mappings
from changecal.service.nd_common import NdFits
from changecal.service.nd_estimates import NdEstimates
from changecal.service.nd_loops import NdLoops
from changecal.service.nd_mappings import NdMappings
from changecal.service.sensor_effects import SensorEffects
from changecal.service.sensors import Sensors
from changecal.service.tokens import Tokens, hash_token
from changecal.service.tuples import Tuples
from changecal.service.uow import IdempotencyKey, UnitOfWork

__all__ = ["CalibrationService", "FunctionCache", "IdempotencyKey", "TupleColumnsCache",
           "hash_token"]


class CalibrationService:
    """The service one app (or command) builds: the domains, and every operation by name."""

    def __init__(self, db: Database, settings: Settings, notifier: Notifier) -> None:
        self.db = db
        self.settings = settings
        self.notifier = notifier
        # what every domain runs on
        self.uow = uow = UnitOfWork(db, settings, notifier)
        self.fits = fits = Fits(db, settings)
        seen = Seen()   # the newest raw readings a controller sent per mapping
        # the domains, each given what it needs (lower ones first)
        self.sensor_effects = effects = SensorEffects(uow, fits, settings)
        self.sensors = Sensors(uow, fits, effects, settings)
        monitor = DriftMonitor(uow, settings)
        self.drift = Drift(uow, fits, monitor, effects)
        self.estimates = Estimates(uow, fits, seen)
        self.attempts = Attempts(uow, fits, self.estimates, monitor, settings)
        self.loops = Loops(uow, fits, monitor, seen)
        self.mappings = Mappings(uow, self.attempts, seen)
        self.tuples = Tuples(uow, fits)
        self.history = History(uow, fits)
        self.tokens = Tokens(uow)
        # mappings of several coordinates (issue 15): their own fits, estimates, loops
        self.nd_fits = nd_fits = NdFits(uow)
        self.nd_mappings = NdMappings(uow)
        self.nd_estimates = NdEstimates(uow, nd_fits)
        self.nd_loops = NdLoops(uow, nd_fits)

        # ---------------------------------------------------------------- the operations
        # several writes as one (changecal.cellfile applies a file whole or not at all)
        self.transaction = uow.transaction
        # mappings and references
        self.create_mapping = self.mappings.create_mapping
        self.list_mappings = self.mappings.list_mappings
        self.require_mapping = self.mappings.require_mapping
        self.get_mapping = self.mappings.get_mapping
        self.update_mapping = self.mappings.update_mapping
        self.delete_mapping = self.mappings.delete_mapping
        self.record_reference = self.mappings.record_reference
        self.list_references = self.mappings.list_references
        self.latest_readings = self.mappings.latest_readings
        # estimates and attempts (Case 1)
        self.estimate = self.estimates.estimate
        self.start_attempt = self.attempts.start_attempt
        self.get_attempt = self.attempts.get_attempt
        self.list_attempts = self.attempts.list_attempts
        self.check_attempt = self.attempts.check_attempt
        self.report_position = self.attempts.report_position
        self.confirm_attempt = self.attempts.confirm_attempt
        self.reject_attempt = self.attempts.reject_attempt
        self.cancel_attempt = self.attempts.cancel_attempt
        self.pending_steps = self.attempts.pending_steps
        self.expire_attempts = self.attempts.expire_attempts
        # corrective loops (Case 2)
        self.start_loop = self.loops.start_loop
        self.observe_loop = self.loops.observe_loop
        self.abort_loop = self.loops.abort_loop
        self.get_loop = self.loops.get_loop
        self.list_loops = self.loops.list_loops
        # tuples and the change function as of a time
        self.list_tuples = self.tuples.list_tuples
        self.import_tuples = self.tuples.import_tuples
        self.set_tuple_active = self.tuples.set_tuple_active
        self.change_function = self.tuples.change_function
        # drift
        self.list_drift_episodes = self.drift.list_drift_episodes
        self.apply_drift = self.drift.apply_drift
        self.dismiss_drift = self.drift.dismiss_drift
        self.check_reference = self.drift.check_reference
        # the sensors of a cell
        self.reference_readings = self.sensors.reference_readings
        self.list_sensors = self.sensors.list_sensors
        self.reset_sensor = self.sensors.reset
        self.undo_sensor_reset = self.sensors.undo_reset
        # history and statistics
        self.events = self.history.events
        self.last_event_id = self.history.last_event_id
        self.stats = self.history.stats
        # tokens
        self.create_token = self.tokens.create_token
        self.list_tokens = self.tokens.list_tokens
        self.revoke_token = self.tokens.revoke_token
        self.authenticate = self.tokens.authenticate
        self.active_token_count = self.tokens.active_token_count
        # mappings of several coordinates (issue 15)
        self.create_nd_mapping = self.nd_mappings.create_nd_mapping
        self.list_nd_mappings = self.nd_mappings.list_nd_mappings
        self.get_nd_mapping = self.nd_mappings.get_nd_mapping
        self.update_nd_mapping = self.nd_mappings.update_nd_mapping
        self.delete_nd_mapping = self.nd_mappings.delete_nd_mapping
        self.record_nd_reference = self.nd_mappings.record_nd_reference
        self.add_nd_tuples = self.nd_mappings.add_nd_tuples
        self.list_nd_tuples = self.nd_mappings.list_nd_tuples
        self.estimate_nd = self.nd_estimates.estimate_nd
        self.nd_function = self.nd_estimates.nd_function
        self.start_nd_loop = self.nd_loops.start_nd_loop
        self.observe_nd_loop = self.nd_loops.observe_nd_loop
        self.abort_nd_loop = self.nd_loops.abort_nd_loop
        self.get_nd_loop = self.nd_loops.get_nd_loop
        self.list_nd_loops = self.nd_loops.list_nd_loops
