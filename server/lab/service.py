"""The lab's part of one rig's server: the status publisher, verification of finished
verification runs, and the calibration policy at start. Built by the app's lifespan."""

from __future__ import annotations

import json
import logging
from types import SimpleNamespace

from sqlalchemy import Engine

from server.lab import verification
from server.lab.gate import check_start
from server.lab.status import LabPublisher, RigStatus
from server.model.events import CalibrationWarningEvent
from server.model.messages import CalibrationWarning
from server.runs.manager import RigService
from server.spec import TestSpec

log = logging.getLogger("hfrr.lab")


class LabService:
    """Publishes this rig's status; judges its verification runs as they complete."""

    def __init__(self, service: RigService, engine: Engine, policy: str) -> None:
        self.service = service
        self.engine = engine
        self.policy = policy
        self.publisher = LabPublisher(service, engine, on_transition=self._on_transition)

    def start(self) -> None:
        self.publisher.start()

    def stop(self) -> None:
        self.publisher.stop()

    def check_start(self, spec: TestSpec) -> list[str]:
        """The calibration gate of every standard start (REST and queue): the warnings of
        this start under the policy, or :class:`server.lab.gate.StartRefused`. They are
        also published with the rig's status until the next start."""
        warnings = check_start(self.engine, self.service.rig_id, spec, self.policy)
        self.publisher.start_warnings = warnings
        return warnings

    def started(self, run_id: str | None, warnings: list[str], by: str) -> None:
        """A start that :meth:`check_start` let through with ``warnings`` has started run
        ``run_id``: they go to the run's events and, typed, to every websocket viewer."""
        if not warnings:
            return
        ev = CalibrationWarningEvent(run_id=run_id, warnings=warnings, policy=self.policy, by=by)
        self.service.events.append(ev)
        self.service.recorder.event(None, ev)
        self.service.publish(
            CalibrationWarning(run_id=run_id, warnings=warnings, policy=self.policy)
        )
        log.warning("run %s started with calibration warnings: %s", run_id, "; ".join(warnings))

    def _on_transition(self, status: RigStatus) -> None:
        run = self.service.run
        if status.state != "completed" or run is None or not run.spec.verification:
            return
        if run.summary is None or run.run_id != status.run_id:
            return
        row = SimpleNamespace(
            id=run.run_id,
            rig_id=self.service.rig_id,
            spec_json=run.spec.model_dump_json(),
            state="completed",
            result_json=None,
            summary_json=json.dumps(run.summary.model_dump()),
            ended_at=run.ended_at,
            started_at=run.started_at,
        )
        try:
            verification.store(self.engine, verification.judge_row(row, by=run.by))
        except verification.NotAVerification as exc:
            log.info("verification run not judged: %s", exc)
