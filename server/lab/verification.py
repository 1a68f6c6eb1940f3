"""Verification runs on the reference fluids: judging, the ``lab_verifications`` table, and
each rig's control chart.

A verification run is a run whose spec has ``verification: true`` and a reference fluid.
Its value is the measured MWSD when a scar was entered (``result_json``), else the simulated
rig's predicted MWSD (``simulated_mwsd_um``); it passes when within the fluid's accepted
value ± band (:mod:`server.lab.reference`). The control chart plots every verification of a
rig as z = (value - accepted) / sigma, sigma = R / 2.8, so both fluids share one chart with
centre 0, warning limits ±2 and action limits ±3, and flags drift with two Westgard-style
rules per fluid: one point beyond 3 sigma (``1_3s``), seven in a row on one side (``7_x``).
"""

from __future__ import annotations

import json
import time
from typing import Any, Literal

from pydantic import BaseModel, Field
from sqlalchemy import Engine, delete, insert, select

from server.lab.reference import ACCEPTED_MWSD_UM, VERIFICATION_INTERVAL_S, reference_for
from server.storage import schema

Source = Literal["simulated", "measured"]
RUN_LENGTH = 7


class Verification(BaseModel):
    """One judged verification run (µm; ``at`` unix s)."""

    run_id: str
    rig_id: str
    fluid: str
    at: float
    value_um: float
    source: Source
    accepted_um: float
    band_um: float
    passed: bool
    by: str | None = None
    z: float = Field(description="(value - accepted) / sigma, sigma = band / 2.8")


class NotAVerification(ValueError):
    """The run is not a verification run or has no value to judge yet."""


def run_value(row: Any) -> tuple[float, Source] | None:
    """The run's scar: the entered MWSD (measured) if any, else the simulated prediction."""
    if row.result_json:
        mwsd = json.loads(row.result_json).get("mwsd_um")
        if isinstance(mwsd, int | float):
            return float(mwsd), "measured"
    sim = json.loads(row.summary_json or "{}").get("simulated_mwsd_um")
    if isinstance(sim, int | float):
        return float(sim), "simulated"
    return None


def judge_row(row: Any, by: str | None = None) -> Verification:
    """Judge a ``runs`` row (raises :class:`NotAVerification`)."""
    spec = json.loads(row.spec_json)
    if not spec.get("verification"):
        raise NotAVerification(f"run {row.id} is not a verification run")
    if row.state != "completed":
        raise NotAVerification(f"run {row.id} ended {row.state}: only a completed run is judged")
    got = run_value(row)
    if got is None:
        raise NotAVerification(f"run {row.id} has no scar yet (enter its result first)")
    value, source = got
    ref = reference_for(spec["fluid"], spec.get("recipe"))
    return Verification(
        run_id=row.id,
        rig_id=row.rig_id,
        fluid=ref.fluid,
        at=float(row.ended_at or row.started_at),
        value_um=value,
        source=source,
        accepted_um=ref.accepted_um,
        band_um=ref.band_um,
        passed=abs(value - ref.accepted_um) <= ref.band_um,
        by=by,
        z=(value - ref.accepted_um) / ref.sigma_um,
    )


def store(engine: Engine, v: Verification) -> None:
    """Insert or replace the verification of ``v.run_id``."""
    t = schema.lab_verifications
    values = v.model_dump(exclude={"z"})
    values["passed"] = int(v.passed)
    with engine.begin() as conn:
        conn.execute(delete(t).where(t.c.run_id == v.run_id))
        conn.execute(insert(t).values(**values))


def _of_row(row: Any) -> Verification:
    """A row as :func:`store` wrote it, back as a Verification (``z`` computed again)."""
    z = (float(row.value_um) - float(row.accepted_um)) / (float(row.band_um) / 2.8)
    return Verification.model_validate({**row._mapping, "passed": bool(row.passed), "z": z})


def list_verifications(engine: Engine, rig_id: str | None = None) -> list[Verification]:
    """Verifications oldest first (of one rig, or all)."""
    t = schema.lab_verifications
    q = select(t).order_by(t.c.at, t.c.run_id)
    if rig_id is not None:
        q = q.where(t.c.rig_id == rig_id)
    with engine.connect() as conn:
        return [_of_row(r) for r in conn.execute(q).all()]


class Flag(BaseModel):
    """A control-chart rule that fired."""

    rule: Literal["1_3s", "7_x"]
    fluid: str
    run_id: str
    message: str


def westgard(points: list[Verification]) -> list[Flag]:
    """Flags over each fluid's series (oldest first): beyond 3 sigma, 7 in a row one side."""
    flags: list[Flag] = []
    for fluid in sorted({p.fluid for p in points}):
        series = [p for p in points if p.fluid == fluid]
        side, n = 0, 0
        for p in series:
            if abs(p.z) > 3.0:
                msg = f"{fluid}: {p.value_um:.0f} µm is beyond 3 sigma ({p.z:+.1f} sigma)"
                flags.append(Flag(rule="1_3s", fluid=fluid, run_id=p.run_id, message=msg))
            s = (p.z > 0) - (p.z < 0)
            n = n + 1 if s != 0 and s == side else (1 if s != 0 else 0)
            side = s
            if n == RUN_LENGTH:
                where = "above" if s > 0 else "below"
                msg = f"{fluid}: {RUN_LENGTH} verifications in a row {where} the accepted value"
                flags.append(Flag(rule="7_x", fluid=fluid, run_id=p.run_id, message=msg))
    return flags


class ControlChart(BaseModel):
    """A rig's control chart (z units: centre 0, warning ±2, action ±3)."""

    rig_id: str
    centre: float = 0.0
    warning_limits: tuple[float, float] = (-2.0, 2.0)
    action_limits: tuple[float, float] = (-3.0, 3.0)
    references: dict[str, dict[str, float]]
    points: list[Verification]
    flags: list[Flag]
    drift: bool


def control_chart(engine: Engine, rig_id: str) -> ControlChart:
    points = list_verifications(engine, rig_id)
    flags = westgard(points)
    refs = {
        f: {"accepted_um": a, "band_um": reference_for(f).band_um}
        for f, a in ACCEPTED_MWSD_UM.items()
    }
    return ControlChart(
        rig_id=rig_id, references=refs, points=points, flags=flags, drift=bool(flags)
    )


def verification_problems(engine: Engine, rig_id: str, now: float | None = None) -> list[str]:
    """Why the rig's verification is not current: a fluid never verified / overdue / failed,
    or a control-chart flag on the latest point of a fluid."""
    now = time.time() if now is None else now
    points = list_verifications(engine, rig_id)
    out: list[str] = []
    for fluid in sorted(ACCEPTED_MWSD_UM):
        mine = [p for p in points if p.fluid == fluid]
        if not mine:
            out.append(f"verification on {fluid} never done")
            continue
        last = mine[-1]
        if not last.passed:
            out.append(
                f"verification on {fluid} failed: {last.value_um:.0f} µm outside "
                f"{last.accepted_um:.0f} ± {last.band_um:.0f} µm ({last.run_id})"
            )
        elif now - last.at > VERIFICATION_INTERVAL_S:
            day = time.strftime("%Y-%m-%d", time.gmtime(last.at))
            out.append(f"verification on {fluid} overdue (last {day})")
    latest = {p.fluid: p.run_id for p in points}
    out += [f.message for f in westgard(points) if latest.get(f.fluid) == f.run_id]
    return out
