"""Unit tests of server/model: the transition tables, events and websocket messages."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from server.devices.rig import RigInfo
from server.model.cycles import CYCLE_FIELDS, CycleBatch, CycleMetrics
from server.model.events import ControlAction, StateChange, TripEvent, event_json, parse_event
from server.model.messages import (
    MESSAGE,
    Cycles,
    Health,
    Hello,
    RigView,
    RunInfo,
    State,
    StateInfo,
    TripMsg,
)
from server.model.queue import QUEUE_TRANSITIONS, QueueError, QueueItem, QueueStatus
from server.model.record import RunRecord
from server.model.states import (
    ACTIVE,
    TRANSITIONS,
    IllegalTransition,
    RunState,
    check_transition,
    recovered,
)
from server.runs.state import StateMachine
from server.spec import TestSpec

# sorted: the targets are sets, and pytest-xdist needs the same order in every worker
ALLOWED = [(a, b) for a, targets in TRANSITIONS.items() for b in sorted(targets)]
FORBIDDEN = [(a, b) for a in RunState for b in RunState if b not in TRANSITIONS[a]]


@pytest.mark.parametrize(("old", "new"), ALLOWED)
def test_every_allowed_run_transition(old: RunState, new: RunState) -> None:
    check_transition(old, new)


@pytest.mark.parametrize(("old", "new"), FORBIDDEN)
def test_every_other_run_transition_is_refused(old: RunState, new: RunState) -> None:
    with pytest.raises(IllegalTransition):
        check_transition(old, new)


def test_interrupted_is_reached_only_by_recovery() -> None:
    assert all(RunState.INTERRUPTED not in targets for targets in TRANSITIONS.values())
    assert TRANSITIONS[RunState.INTERRUPTED] == frozenset()
    for state in ACTIVE:
        assert recovered(state) is RunState.INTERRUPTED
    with pytest.raises(IllegalTransition):
        recovered(RunState.COMPLETED)


def test_state_machine_numbers_its_transitions() -> None:
    m = StateMachine()
    a = m.transition(RunState.STARTING, run_id="r", by="op")
    b = m.transition(RunState.RUNNING, run_id="r", reason="ramp_done")
    assert (a.seq, b.seq, b.previous, m.state) == (1, 2, RunState.STARTING, RunState.RUNNING)
    with pytest.raises(IllegalTransition):
        m.transition(RunState.IDLE, run_id="r")
    assert m.state is RunState.RUNNING and m.last is b


QUEUE_ALLOWED = [(a, b) for a, targets in QUEUE_TRANSITIONS.items() for b in sorted(targets)]
QUEUE_FORBIDDEN = [
    (a, b) for a in QueueStatus for b in QueueStatus if b not in QUEUE_TRANSITIONS[a]
]


def _item(status: QueueStatus) -> QueueItem:
    return QueueItem(id="q1", position=1.0, spec=TestSpec(), status=status)


@pytest.mark.parametrize(("old", "new"), QUEUE_ALLOWED)
def test_every_allowed_queue_move(old: QueueStatus, new: QueueStatus) -> None:
    item = _item(old)
    item.move(new)
    assert item.status is new


@pytest.mark.parametrize(("old", "new"), QUEUE_FORBIDDEN)
def test_every_other_queue_move_is_refused(old: QueueStatus, new: QueueStatus) -> None:
    item = _item(old)
    with pytest.raises(QueueError):
        item.move(new)
    assert item.status is old


def test_queue_item_round_trip() -> None:
    item = _item(QueueStatus.DONE)
    item.outcome = RunState.TRIPPED
    back = QueueItem.model_validate_json(item.model_dump_json())
    assert back == item and back.outcome is RunState.TRIPPED


def test_events_round_trip_through_their_stored_form() -> None:
    events = [
        StateChange(previous=RunState.IDLE, state=RunState.STARTING, by="op@a", run_id="r"),
        ControlAction(action="queue_add", by="op@a", items=["a", "b"]),
        TripEvent(reason="voltage", values={"voltage_v": 43.0, "column": "voltage_v"}),
    ]
    for ev in events:
        back = parse_event(event_json(ev), row_id=7)
        assert type(back) is type(ev) and back.id == 7
        assert back.model_copy(update={"id": None}) == ev
    stored = json.loads(event_json(events[1]))
    assert "id" not in stored and "operator" not in stored  # unset fields are not stored


def test_state_events_stored_with_from_and_to_still_read() -> None:
    old = '{"type": "state", "from": "running", "to": "interrupted", "at": 5.0}'
    ev = parse_event(old)
    assert isinstance(ev, StateChange)
    assert (ev.previous, ev.state, ev.at) == (RunState.RUNNING, RunState.INTERRUPTED, 5.0)
    assert {"previous", "state"} <= json.loads(event_json(ev)).keys()


def test_unknown_event_type_is_refused() -> None:
    with pytest.raises(ValueError, match="type"):
        parse_event('{"type": "nonsense", "at": 1.0}')


def _cycle(n: int, amp: float) -> CycleMetrics:
    return CycleMetrics(n, 0.02 * n, amp, 200.0, 0.1, 0.01, 0.6, 0.1, 6.0, 3.0 + n)


def test_websocket_messages_round_trip() -> None:
    run = RunRecord(run_id="r", spec=TestSpec(), started_at=1.0)
    run.add_cycles([_cycle(i, 200.0) for i in range(50)])
    run.summary = run.summarise()
    info = StateInfo(state=RunState.RUNNING, previous=RunState.STARTING, values={"x": 1.5})
    rig = RigInfo(kind="sim", rig_id="rig-a", sample_rate_hz=10_000.0)
    health = Health(connected=True, driving=True, worker_alive=True)
    messages = [
        Hello(rig=RigView(**rig.model_dump(), health=health), state=info, role="viewer"),
        State(state=info, run=run.info()),
        Cycles(run_id="r", metrics=[_cycle(3, 199.0), _cycle(4, 199.5)]),
        TripMsg(run_id="r", reason="travel", values={"position_m": 0.002}),
    ]
    for msg in messages:
        back = MESSAGE.validate_json(msg.model_dump_json())
        assert back == msg
    run_back = MESSAGE.validate_json(messages[1].model_dump_json())
    assert isinstance(run_back, State) and isinstance(run_back.run, RunInfo)
    assert run_back.run.summary is not None and run_back.run.summary.cycles == 50


def test_summary_figures() -> None:
    run = RunRecord(run_id="r", spec=TestSpec(), started_at=1.0, samples=1000, elapsed_s=1.0)
    run.add_cycles([_cycle(i, 150.0 if i < 10 else 200.0) for i in range(50)])
    s = run.summarise()
    assert s.cycles == 50 and s.samples == 1000
    assert s.amplitude_um == pytest.approx(200.0) and s.rel_amplitude_error == pytest.approx(0.0)
    assert s.peak_voltage_v == pytest.approx(3.0 + 49)
    assert s.t_converge_s == pytest.approx(0.02 * 10)
    empty = RunRecord(run_id="e", spec=TestSpec(), started_at=1.0).summarise()
    assert empty.cycles == 0 and empty.amplitude_um is None


def _run_stats_one_by_one(rows: list[CycleMetrics], tol: float = 0.01) -> tuple[Any, ...]:
    """The run statistics by the per-cycle rule (the reference of the column code)."""
    mu, film, peak, t_conv = [], [], 0.0, None
    for r in rows:
        if math.isfinite(r.friction_coefficient):
            mu.append(r.friction_coefficient)
        if math.isfinite(r.film_pct):
            film.append(r.film_pct)
        peak = max(peak, r.peak_voltage_v)
        ok = r.target_um > 0 and abs(r.amplitude_um / r.target_um - 1.0) <= tol
        t_conv = None if not ok else (r.t_s if t_conv is None else t_conv)
    return len(rows), sum(mu), len(mu), sum(film), len(film), peak, t_conv


def test_cycle_batches_keep_the_run_statistics_of_their_rows() -> None:
    rng = np.random.default_rng(3)
    n = 700
    cols: dict[str, Any] = {f: rng.normal(1.0, 0.2, n) for f in CYCLE_FIELDS}
    cols["index"] = np.arange(n)
    cols["t_s"] = np.arange(n) * 0.02
    cols["target_um"] = np.full(n, 100.0)
    cols["amplitude_um"] = 100.0 + rng.choice([0.0, 0.5, 3.0], n, p=[0.6, 0.3, 0.1])
    cols["amplitude_um"][-40:] = 100.2  # a final stretch in band
    cols["friction_coefficient"][::7] = np.nan
    cols["film_pct"][::5] = np.nan
    cols["peak_voltage_v"][[5, 300]] = np.nan  # a batch's other cycles still count:
    cols["peak_voltage_v"][301] = 9.0  # the run's peak, in the batch with a NaN
    whole = CycleBatch(cols)
    rows = whole.rows()
    assert len(whole) == n and whole[-1] == rows[-1] and list(whole)[3] == rows[3]
    assert CycleBatch.from_rows(rows).columns["t_s"].tolist() == cols["t_s"].tolist()
    run = RunRecord(run_id="r", spec=TestSpec(), started_at=0.0)
    starts = [*range(100), *range(100, n, 64)]  # live blocks (a cycle each), then batch runs
    for a, b in zip(starts, [*starts[1:], n], strict=True):
        run.add_cycles(CycleBatch({f: v[a:b] for f, v in cols.items()}))
    got = (run.n_cycles, run.mu_sum, run.mu_n, run.film_sum, run.film_n)
    ref = _run_stats_one_by_one(rows)
    assert got == pytest.approx(ref[:5], rel=1e-12)
    assert (run.peak_voltage_v, run.t_converge_s) == (ref[5], ref[6])
    assert run.t_converge_s is not None and run.t_converge_s <= 0.02 * (n - 40) + 1e-9
    assert [c.index for c in run.cycles] == list(range(n))  # fewer than MAX_CYCLES_KEPT
