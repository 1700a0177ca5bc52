"""The SDK's n-D calls against the live service (issue 15): the loop helper yields move
vectors and learns on the peg-in-hole cell (sim/peghole.py); estimates return vectors; a loop
left by a controller's error is aborted; found positions and the function for plots."""

from __future__ import annotations

import numpy as np
import pytest

from changecal.sdk import ChangeCal, ConflictError, NdEstimate, ValidationError
from sim import peghole

COORDINATES = [dict(name="x", unit="mm", range_lo=-5.0, range_hi=5.0, tolerance=0.5),
               dict(name="y", unit="mm", range_lo=-5.0, range_hi=5.0, tolerance=0.5)]
SIGNALS = [dict(name="Fx", expression="fx", unit="N", noise_band=0.12),
           dict(name="Fy", expression="fy", unit="N", noise_band=0.12)]


def ft(peg: peghole.PegAtHole, rng: np.random.Generator, m: int = 9) -> dict:
    raw = peg.readings(m, rng)
    return {"fx": raw[:, 0], "fy": raw[:, 1]}          # numpy arrays: the SDK sends lists


def setup_peg(cc: ChangeCal, rng: np.random.Generator) -> None:
    ref = ft(peghole.PegAtHole.at_reference(0.0, 0.0), rng, 16)
    cc.create_nd_mapping("Peg", COORDINATES, SIGNALS,
                         reference={"pose": [0.0, 0.0],
                                    "readings": {k: v.tolist() for k, v in ref.items()}})


def test_loop_helper_yields_move_vectors_and_learns(cc: ChangeCal):
    rng = np.random.default_rng(7)
    setup_peg(cc, rng)
    moves = []
    for _ in range(14):
        peg = peghole.PegAtHole.at_reference(*rng.uniform(-4.5, 4.5, 2))
        with cc.nd_corrective_loop("Peg", ft(peg, rng)) as loop:
            for move in loop:
                assert isinstance(move, tuple) and len(move) == 2
                peg.correct(move)
                loop.observe(ft(peg, rng))
        res = loop.result
        assert res.aligned and res.finished and res.reason == "within_noise_band", res
        assert np.all(np.abs(peg.offset) <= peghole.TOLERANCE_MM)
        assert res.tuples_learned + res.tuples_dropped == res.moves
        moves.append(res.moves)
    assert np.mean(moves[-5:]) < np.mean(moves[:3]) and min(moves[-5:]) <= 1, moves
    tuples = cc.nd_tuples("Peg")
    assert len(tuples) == sum(cc.get_nd_loop(i).info.tuples_learned
                              for i in {t["loop_id"] for t in tuples})
    assert all(abs(v) <= 5.0 for t in tuples for v in t["x"])
    est = cc.get_nd_correction("Peg", ft(peghole.PegAtHole.at_reference(2.0, 1.0), rng))
    assert isinstance(est, NdEstimate) and est.fit["method"] in ("rbf", "lwlr")
    assert len(est.x_est) == len(est.expected_error) == 2 and est.coordinates == ("x", "y")
    assert np.allclose(est.x_est, [2.0, 1.0], atol=0.5), est
    path = cc.get_nd_loop(loop.id).info.steps
    assert [s["k"] for s in path] == list(range(loop.result.moves + 1))
    f = cc.nd_function("Peg", points=9, grid=5)
    assert len(f["slices"]) == 2 and len(f["grid"]["signals"][0]) == 5


def test_a_failed_controller_aborts_and_refusals_are_errors(cc: ChangeCal):
    rng = np.random.default_rng(8)
    setup_peg(cc, rng)
    peg = peghole.PegAtHole.at_reference(3.0, 3.0)
    with pytest.raises(RuntimeError), cc.nd_corrective_loop("Peg", ft(peg, rng)) as loop:
        for _move in loop:
            raise RuntimeError("robot fault")
    assert loop.status == "aborted" and cc.get_nd_loop(loop.id).status == "aborted"
    loop = cc.nd_corrective_loop("Peg", ft(peg, rng))
    moves = iter(loop)
    next(moves)
    with pytest.raises(ConflictError, match="observe"):
        next(moves)
    assert loop.abort("operator stop").status == "aborted"
    assert loop.abort().status == "aborted"
    with pytest.raises(ValidationError) as err:
        cc.add_nd_tuples("Peg", [{"x": [1.0, 9.0], "s": [1.0, 1.0]}])
    assert err.value.errors[0].field == "tuples.0.x.1"
    stored = cc.add_nd_tuples("Peg", [{"x": [1.0, 2.0], "readings": ft(
        peghole.PegAtHole.at_reference(1.0, 2.0), rng), "source": "manual_guidance"}])
    assert stored == 1 and cc.nd_tuples("Peg")[0]["source"] == "manual_guidance"
    assert cc.nd_mapping("Peg").active_tuples == 1


def test_the_reference_recorded_after_creation(cc: ChangeCal):
    """A mapping created without a reference gets one from the SDK (readings or the signal
    vector); a call with neither, or a pose of the wrong length, is refused by its field."""
    rng = np.random.default_rng(3)
    cc.create_nd_mapping("Peg later", COORDINATES, SIGNALS)
    assert cc.nd_mapping("Peg later").reference is None
    ref = ft(peghole.PegAtHole.at_reference(0.0, 0.0), rng, 16)
    m = cc.record_nd_reference("Peg later", [0.0, 0.0], readings=ref, note="peg seated")
    assert m.reference is not None and m.reference["pose"] == [0.0, 0.0]
    assert m.reference["note"] == "peg seated"
    m = cc.record_nd_reference("Peg later", [0.0, 0.0], s_ref=[0.1, -0.2])
    assert m.reference["s_ref"] == pytest.approx([0.1, -0.2])
    with pytest.raises(ValidationError):
        cc.record_nd_reference("Peg later", [0.0, 0.0])
    with pytest.raises(ValidationError) as err:
        cc.record_nd_reference("Peg later", [0.0], s_ref=[0.0, 0.0])
    assert "pose" in str(err.value)
