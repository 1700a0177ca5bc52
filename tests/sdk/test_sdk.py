"""The Python SDK against a live service: the paper's program, person-in-the-loop, corrective
loops, errors, and retries that never duplicate (a transport that loses the first answer)."""

from __future__ import annotations

import math
import random
import threading
import time
from datetime import UTC, datetime

import httpx
import pytest

from changecal.sdk import (
    Attempt,
    AuthError,
    ChangeCal,
    ChangeCalError,
    ConflictError,
    ConnectionFailed,
    Estimate,
    GoneError,
    Mapping,
    NotFoundError,
    UnavailableError,
    ValidationError,
    WaitTimeout,
)
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION, LiveServer, free_port

API = "/api/v1"

# -- the simulated cell -------------------------------------------------------------------------
# Distance: sensor 1 sees the rod at 300 mm + x and falls off exponentially (GP2D12-like,
# raw counts). The reference is the rod at x = 0 with the robot at P_REF.
P_REF = 500.0
D0 = 300.0


def sensor1(x: float) -> float:
    return 2000.0 * math.exp(-(D0 + x) / 200.0)


# Rotation: sensor1 - sensor2 follows an arcus tangens of the remaining angle (deg).
def rotation_readings(remaining: float) -> dict[str, float]:
    half = 45.0 * math.atan(remaining / 4.0)
    return {"sensor1": 500.0 + half, "sensor2": 480.0 - half}


GRIP_TOLERANCE = 3.0  # mm: the vacuum gripper still grasps the rod


def setup_cell(cc: ChangeCal) -> tuple[Mapping, Mapping]:
    dist = cc.create_mapping(**TABLE2_DISTANCE)
    rot = cc.create_mapping(**TABLE2_ROTATION)
    dist = cc.record_reference("Distance", P_REF, {"sensor1": sensor1(0.0)})
    rot = cc.record_reference(rot, 0.0, rotation_readings(0.0))
    return dist, rot


# -- Case 1 -------------------------------------------------------------------------------------


def test_case1_estimates_improve_with_right_wrong_and_search(cc):
    dist, rot = setup_cell(cc)
    assert dist.case == "estimate" and dist.channels == ("sensor1",) and dist.p_ref == P_REF
    assert rot.case == "corrective_loop" and rot.s_ref == pytest.approx(20.0)
    assert cc.mapping("Distance").id == dist.id == cc.mapping(dist.id).id

    grid = [-200.0, -120.0, -60.0, -20.0, 20.0, 60.0, 120.0, 200.0]

    def grid_error() -> float:
        return sum(abs(cc.get_correction("Distance", {"sensor1": sensor1(x)}).x_est - x)
                   for x in grid) / len(grid)

    before = grid_error()
    rng = random.Random(7)
    errors, right = [], []
    for i in range(30):
        x = rng.uniform(-200.0, 200.0)
        att = cc.attempt("Distance", {"sensor1": sensor1(x)})
        assert isinstance(att, Attempt) and att.state == "awaiting_check"
        assert att.p_est == pytest.approx(P_REF + att.x_est)
        err = abs(att.x_est - x)
        errors.append(err)
        if err <= GRIP_TOLERANCE:                      # grasped: the estimate was right
            assert att.right().state == "learned"
            right.append(True)
        else:                                          # search the belt, report the find
            right.append(False)
            if i % 2:
                att.wrong(guidance="search")
                assert att.next_action.startswith("search")
                att.found(P_REF + x)
            else:
                att = cc.update("Distance", P_REF + x)  # the paper's shortcut
            assert att.state == "learned" and att.info.found_x == pytest.approx(x)
        assert att.info.tuple_id is not None

    after = grid_error()
    assert not right[0]                                # the initial straight line is bad
    assert after < before / 20, (before, after)
    assert sum(errors[-10:]) < sum(errors[:10]) / 10, errors
    assert sum(right[-10:]) >= 8, right

    tuples = cc.tuples("Distance")
    assert len(tuples) == 30
    assert {t.source for t in tuples} == {"search", "confirmed_estimate"}
    stats = cc.stats(dist)
    assert stats.kind == "attempt" and stats.executions == 30
    assert stats.successes == sum(right) and stats.last20_rate >= 0.7
    fn = cc.change_function("Distance")
    assert not fn.initial and fn.tuples_used == 30 and not fn.increasing
    then = cc.change_function("Distance", at=dist.updated_at)
    assert then.initial and then.tuples_used == 0

    est = cc.get_correction("Distance", {"sensor1": sensor1(0.0) + 1.0})
    # inside the noise band: no change detected, and the estimate is the function's (near 0)
    assert isinstance(est, Estimate) and not est.change_detected
    assert est.x_est == pytest.approx(0.0, abs=1.0)


def test_manual_guidance_waits_for_a_person(cc, live_server):
    setup_cell(cc)
    done = threading.Event()
    answered: list[tuple[int, str]] = []
    answers: dict[int, str] = {}  # attempt id -> the step kind the person answers for it

    def person() -> None:
        """The operator in the browser: sees a pending step and, after a moment, confirms."""
        with httpx.Client(base_url=live_server.url + API, timeout=5) as http:
            while not done.is_set():
                for step in http.get("/guidance").json():
                    if answers.get(step["attempt_id"]) != step["kind"]:
                        continue
                    time.sleep(0.15)
                    r = http.post(f"/attempts/{step['attempt_id']}/confirm")
                    assert r.status_code == 200, r.text
                    answered.append((step["attempt_id"], step["kind"]))
                time.sleep(0.02)

    thread = threading.Thread(target=person, daemon=True)
    thread.start()
    try:
        # Guide first: the person jogs the robot onto the part and confirms; then the
        # controller reports where the robot is.
        x = 150.0
        att = cc.attempt("Distance", {"sensor1": sensor1(x)})
        answers[att.id] = "guide"
        att.wrong(guidance="manual")
        assert att.waiting_for_person and att.next_action.startswith("wait")
        t0 = time.monotonic()
        assert att.wait(timeout=10, poll=0.05) == "awaiting_position"
        assert time.monotonic() - t0 >= 0.1 and not att.waiting_for_person
        assert att.found(P_REF + x).state == "learned"

        # Report first: the controller reports the guided position, a person confirms it.
        y = -90.0
        other = cc.attempt("Distance", {"sensor1": sensor1(y)})
        answers[other.id] = "confirm"
        other.wrong(guidance="manual").found(P_REF + y)
        assert other.state == "awaiting_confirmation" and other.waiting_for_person
        assert other.wait(timeout=10, poll=0.05) == "learned"
    finally:
        done.set()
        thread.join(5)
    assert answered == [(att.id, "guide"), (other.id, "confirm")]
    learned = cc.tuples("Distance", source="manual_guidance")
    assert [(t.attempt_id, t.x) for t in learned] == [(att.id, pytest.approx(x)),
                                                      (other.id, pytest.approx(y))]
    assert cc.pending_steps("Distance") == []


def test_wait_times_out_clearly_and_returns_at_once_when_nobody_is_needed(cc):
    setup_cell(cc)
    att = cc.attempt("Distance", {"sensor1": sensor1(80.0)})
    assert att.wait(timeout=0.01) == "awaiting_check"  # the controller checks, not a person
    att.wrong(guidance="manual")
    t0 = time.monotonic()
    with pytest.raises(WaitTimeout) as info:
        att.wait(timeout=0.3, poll=0.05)
    assert 0.25 <= time.monotonic() - t0 < 2
    assert isinstance(info.value, TimeoutError) and isinstance(info.value, ChangeCalError)
    assert f"attempt {att.id}" in str(info.value) and "person" in str(info.value)
    assert att.cancel("the part left").state == "cancelled"


# -- Case 2 -------------------------------------------------------------------------------------


def test_corrective_loops_converge_on_an_arctan_signal_and_learn(cc):
    setup_cell(cc)
    rng = random.Random(3)
    results = []
    for _ in range(20):
        target = rng.choice([-1, 1]) * rng.uniform(1.5, 9.0)
        applied = 0.0
        with cc.corrective_loop("Rotation", rotation_readings(target)) as loop:
            for move in loop:
                applied += move
                loop.observe(rotation_readings(target - applied))
        res = loop.result
        assert res.aligned and res.finished and res.reason == "within_noise_band", res
        assert applied == pytest.approx(res.correction)
        assert abs(applied - target) < 0.45               # within the noise band of 10
        assert res.tuples_learned == res.moves >= 1
        results.append(res)
    moves = [r.moves for r in results]
    single = [m == 1 for m in moves]
    assert moves[0] >= 2, moves                            # the bad straight line at first
    assert sum(single[:5]) <= 2 and sum(single[-10:]) >= 7, moves  # the paper: 14 of 20
    assert len(cc.tuples("Rotation", source="corrective_loop")) == sum(moves)
    stats = cc.stats("Rotation")
    assert stats.kind == "loop" and stats.executions == 20
    assert stats.successes == sum(single)


def test_loop_is_aborted_when_the_controller_fails_and_must_be_observed(cc):
    setup_cell(cc)
    with pytest.raises(RuntimeError), cc.corrective_loop("Rotation",
                                                         rotation_readings(6.0)) as loop:
        for _move in loop:
            raise RuntimeError("robot fault")
    assert loop.status == "aborted" and not loop.result.aligned
    assert cc.get_loop(loop.id).status == "aborted"

    loop = cc.corrective_loop("Rotation", rotation_readings(-4.0))
    moves = iter(loop)
    next(moves)
    with pytest.raises(ConflictError, match="observe"):
        next(moves)                                         # no readings after the move
    assert loop.abort("operator stop").status == "aborted"
    assert loop.abort().status == "aborted"                 # a no-op once ended
    with pytest.raises(ConflictError):
        loop.observe(rotation_readings(0.0))

    aligned = cc.corrective_loop("Rotation", rotation_readings(0.1))  # inside the noise band
    assert list(aligned) == [] and aligned.result.aligned and aligned.result.moves == 0


# -- errors -------------------------------------------------------------------------------------


def test_errors_map_to_exceptions_with_field_names(cc):
    setup_cell(cc)
    with pytest.raises(NotFoundError) as nf:
        cc.mapping(99_999)
    assert nf.value.status == 404 and nf.value.fields == ("mapping_id",)
    with pytest.raises(NotFoundError):
        cc.mapping("No such mapping")
    with pytest.raises(NotFoundError):
        cc.get_attempt(424_242)

    with pytest.raises(ValidationError) as bad:
        cc.create_mapping(**{**TABLE2_DISTANCE, "name": "D2", "noise_band": -1})
    assert bad.value.status == 422 and "noise_band" in bad.value.fields
    assert bad.value.message_for("noise_band")
    with pytest.raises(ValidationError) as bad:
        cc.create_mapping(**{**TABLE2_DISTANCE, "name": "D3", "range_lo": 10.0,
                             "range_hi": -10.0})
    assert "range_hi" in bad.value.fields
    with pytest.raises(ValidationError) as bad:
        cc.attempt("Distance", {"sensor7": 400.0})
    assert any(f.startswith("readings") for f in bad.value.fields), bad.value.errors
    with pytest.raises(ValidationError) as bad:
        cc.get_correction("Distance", {"sensor1": "four hundred"})
    assert any(f.startswith("readings") for f in bad.value.fields)

    with pytest.raises(ConflictError) as dup:
        cc.create_mapping(**TABLE2_DISTANCE)
    assert dup.value.status == 409 and dup.value.fields == ("name",)
    with pytest.raises(ConflictError, match="corrective loops"):
        cc.attempt("Rotation", rotation_readings(2.0))
    att = cc.attempt("Distance", {"sensor1": sensor1(10.0)}).right()
    with pytest.raises(ConflictError) as late:
        att.wrong()
    assert late.value.status == 409 and "learned" in late.value.detail
    with pytest.raises(ValidationError) as out:
        cc.attempt("Distance", {"sensor1": sensor1(10.0)}).wrong().found(P_REF + 900.0)
    assert out.value.fields == ("position",)

    fresh = ChangeCal(f"http://127.0.0.1:{free_port()}", retries=0)
    with fresh, pytest.raises(ConflictError, match="no attempt"):
        fresh.update(1, 0.0)


def test_tokens_auth_errors(cc, live_server, settings):
    made = httpx.post(f"{live_server.url}{API}/tokens", json={"name": "cell 1", "role": "viewer"})
    assert made.status_code == 201, made.text
    with LiveServer(settings.model_copy(update={"auth": "required"})) as locked:
        with ChangeCal(locked.url, retries=0) as anon, pytest.raises(AuthError) as e401:
            anon.mappings()
        assert e401.value.status == 401
        with ChangeCal(locked.url, token="cc_wrong", retries=0) as bogus, \
                pytest.raises(AuthError) as e:
            bogus.mappings()
        assert e.value.status == 401
        with ChangeCal(locked.url, token=made.json()["token"], retries=0) as viewer:
            assert viewer.mappings() == []
            with pytest.raises(AuthError) as e403:
                viewer.create_mapping(**TABLE2_DISTANCE)
            assert e403.value.status == 403 and "operator" in e403.value.detail


def test_unreachable_service_is_connection_failed(cc):
    with ChangeCal(f"http://127.0.0.1:{free_port()}", retries=2, backoff=0.01,
                   timeout=0.5) as dead:
        t0 = time.monotonic()
        with pytest.raises(ConnectionFailed) as info:
            dead.health()
        assert time.monotonic() - t0 < 3
    assert info.value.status is None and "3 tries" in str(info.value)
    assert dead._http.is_closed


# -- retries ------------------------------------------------------------------------------------


class LosesFirstAnswer(httpx.BaseTransport):
    """A real HTTP transport that performs the request, then drops the answer of the first
    matching POST (as a network cut after the server committed): httpx.ReadTimeout."""

    def __init__(self, path_suffix: str, drops: int = 1) -> None:
        self.inner = httpx.HTTPTransport()
        self.suffix = path_suffix
        self.drops = drops
        self.keys: list[str | None] = []

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        response = self.inner.handle_request(request)
        if request.method == "POST" and request.url.path.endswith(self.suffix):
            self.keys.append(request.headers.get("Idempotency-Key"))
            if self.drops > 0:
                self.drops -= 1
                response.read()
                response.close()
                raise httpx.ReadTimeout("answer lost", request=request)
        return response

    def close(self) -> None:
        self.inner.close()


class Answers503(httpx.BaseTransport):
    """A real HTTP transport behind a proxy that answers 503 (Retry-After: 1) the first
    ``times`` times, without passing the request on."""

    def __init__(self, times: int) -> None:
        self.inner = httpx.HTTPTransport()
        self.times = times
        self.keys: list[str | None] = []

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        self.keys.append(request.headers.get("Idempotency-Key"))
        if self.times > 0:
            self.times -= 1
            return httpx.Response(503, headers={"Retry-After": "1"}, request=request,
                                  json={"detail": "the database is unavailable", "errors": []})
        return self.inner.handle_request(request)

    def close(self) -> None:
        self.inner.close()


def test_retry_after_a_lost_answer_creates_exactly_one_attempt(cc, live_server):
    dist, _ = setup_cell(cc)
    drop = LosesFirstAnswer("/attempts")
    with ChangeCal(live_server.url, retries=3, backoff=0.01, transport=drop) as flaky:
        att = flaky.attempt("Distance", {"sensor1": sensor1(50.0)})
    assert len(drop.keys) == 2 and drop.keys[0] == drop.keys[1] and drop.keys[0]
    listed = cc.attempts(dist)
    assert [a.id for a in listed] == [att.id]

    # A lost answer to the check: the retry replays it; one tuple, no 409.
    drop = LosesFirstAnswer("/check")
    with ChangeCal(live_server.url, retries=3, backoff=0.01, transport=drop) as flaky:
        again = flaky.get_attempt(att.id).wrong(guidance="search")
        assert again.state == "awaiting_guidance"
        again.found(P_REF + 50.0)
    assert drop.keys[0] == drop.keys[1]
    assert len(cc.tuples(dist)) == 1 and cc.get_attempt(att.id).learned

    # Each call has its own key: two calls are two attempts.
    drop = LosesFirstAnswer("/attempts", drops=0)
    with ChangeCal(live_server.url, transport=drop) as client:
        client.attempt("Distance", {"sensor1": sensor1(50.0)})
        client.attempt("Distance", {"sensor1": sensor1(50.0)})
    assert len(set(drop.keys)) == 2 and len(cc.attempts(dist)) == 3

    # Without retries the lost answer surfaces, though the service did the work.
    drop = LosesFirstAnswer("/attempts")
    with ChangeCal(live_server.url, retries=0, transport=drop) as once:
        with pytest.raises(ConnectionFailed, match="ReadTimeout"):
            once.attempt("Distance", {"sensor1": sensor1(50.0)})
    assert len(cc.attempts(dist)) == 4


def test_503_is_retried_after_retry_after_then_raised(cc, live_server):
    setup_cell(cc)
    proxy = Answers503(times=1)
    with ChangeCal(live_server.url, retries=2, backoff=0.001, transport=proxy) as client:
        t0 = time.monotonic()
        att = client.attempt("Distance", {"sensor1": sensor1(20.0)})
        assert time.monotonic() - t0 >= 0.95            # Retry-After: 1, not the 1 ms backoff
    assert att.state == "awaiting_check" and proxy.keys[0] == proxy.keys[1]

    proxy = Answers503(times=5)
    with ChangeCal(live_server.url, retries=1, backoff=0.001, max_backoff=0.001,
                   transport=proxy) as client, pytest.raises(UnavailableError) as info:
        client._pause = lambda *_: 0.0  # type: ignore[method-assign]  # keep the test fast
        client.health()
    assert info.value.status == 503 and len(proxy.keys) == 2


def test_client_basics(live_server):
    with ChangeCal(live_server.url + "/api/v1/") as cc:
        assert cc.health()["status"] == "ok" and cc.whoami()["role"] == "admin"
        m = cc.create_mapping(**TABLE2_DISTANCE)
        assert m.reference is None and m.revision == 1
        with pytest.raises(ConflictError, match="reference"):
            cc.get_correction(m, {"sensor1": 1.0})
        m2 = cc.update_mapping("Distance", name="Distance x", estimator="linear")
        assert (m2.id, m2.name, m2.estimator) == (m.id, "Distance x", "linear")
        assert cc.mapping("Distance x").id == m.id
        assert cc.ensure_mapping(**{**TABLE2_DISTANCE, "name": "Distance x"}).id == m.id
        t = cc.add_tuple(m, 10.0, -20.0, note="datasheet")
        res = cc.import_tuples(m, [(-10.0, 25.0), {"x": 30.0, "s": -50.0}], chunk_size=1)
        assert res.imported == 2 and t.source == "seed"
        assert cc.discard_tuple(t.id, "outlier").active is False
        assert cc.restore_tuple(t.id).active is True
        assert len(cc.tuples(m, active=True, since=datetime(2000, 1, 1, tzinfo=UTC))) == 3
        assert [e.kind for e in cc.events(m)][:1] == ["mapping.created"]
        gone = cc.delete_mapping("Distance x")
        assert gone.deleted_at is not None
        with pytest.raises(NotFoundError):
            cc.mapping("Distance x")
        with pytest.raises(GoneError) as gone_by_id:
            cc.mapping(m.id)
        assert gone_by_id.value.status == 410 and gone_by_id.value.deleted_at
        with pytest.raises(Exception) as frozen:
            m.name = "x"  # type: ignore[misc]
        assert "cannot assign" in str(frozen.value)
    assert cc._http.is_closed


def test_drift_through_the_sdk(cc):
    """A reference check finds an offset: the SDK sees the episode on the mapping, in the
    list, and dismisses it; the fields of the policy come back."""
    dist, _ = setup_cell(cc)
    assert (dist.drift_policy, dist.drift, dist.drift_statistic) == ("auto", None, 0.0)
    ok = cc.check_reference("Distance", {"sensor1": sensor1(0.0)})
    assert ok.within_noise_band and ok.episode is None and ok.offset == pytest.approx(0.0)
    # within the automatic bound (3 noise bands of 5): re-referenced by itself
    check = cc.check_reference("Distance", {"sensor1": sensor1(0.0) + 12.0})
    assert not check.within_noise_band and check.re_referenced
    assert check.episode is not None and check.episode.open
    assert check.episode.source == "reference_check"
    dist = cc.mapping("Distance")
    assert dist.drift is not None and dist.drift.id == check.episode.id
    assert dist.s_ref == pytest.approx(sensor1(0.0) + 12.0)
    episodes = cc.drift_episodes(dist)
    assert [e.id for e in episodes] == [check.episode.id]
    closed = cc.dismiss_drift(episodes[0], "sensor cleaned")
    assert closed.status == "dismissed" and closed.resolution == "sensor cleaned"
    assert cc.mapping("Distance").drift is None
    with pytest.raises(ConflictError):
        cc.dismiss_drift(closed.id)
    changed = cc.update_mapping(dist, drift_policy="window", drift_window=20)
    assert (changed.drift_policy, changed.drift_window) == ("window", 20)


def test_a_number_json_cannot_carry_is_a_validation_error_naming_its_field(cc):
    """NaN and infinity never reach the wire (JSON has neither): the SDK says which field, as
    the service's 422 would, and nothing is stored."""
    setup_cell(cc)
    before = len(cc.tuples("Distance"))
    with pytest.raises(ValidationError) as bad:
        cc.attempt("Distance", {"sensor1": float("nan")})
    assert bad.value.fields == ("readings.sensor1",) and bad.value.status is None
    with pytest.raises(ValidationError) as bad:
        cc.attempt("Distance", {"sensor1": [400.0, float("inf")]})
    assert bad.value.fields == ("readings.sensor1[1]",)
    att = cc.attempt("Distance", {"sensor1": sensor1(10.0)}).wrong()
    with pytest.raises(ValidationError) as bad:
        att.found(float("nan"))
    assert bad.value.fields == ("position",)
    assert len(cc.tuples("Distance")) == before
