"""One run as the worker knows it, and its id."""

from __future__ import annotations

import math
import secrets
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from server.model.cycles import CycleBatch, CycleMetrics
from server.model.messages import RunInfo
from server.model.states import RunState
from server.model.summary import RunSummary, summarise
from server.model.values import Values
from server.spec import TestSpec

#: Cycles a run keeps in memory for its summary (the run log stores all of them).
MAX_CYCLES_KEPT = 20000
#: Batches of them kept before they are merged into one.
_BATCHES_KEPT = 32


def new_run_id(rig_id: str) -> str:
    """Unique across rigs: rig id, UTC start time and a random suffix."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    return f"{rig_id}-{stamp}-{secrets.token_hex(3)}"


@dataclass
class RunRecord:
    """One run. Times: ``started_at`` unix s, ``t_start_s`` rig s."""

    run_id: str
    spec: TestSpec
    started_at: float
    t_start_s: float = math.nan
    state: RunState = RunState.STARTING
    ended_at: float | None = None
    reason: str | None = None
    values: Values = field(default_factory=dict)
    summary: RunSummary | None = None
    by: str | None = None
    elapsed_s: float = 0.0
    samples: int = 0
    #: the most recent cycles' batches (see ``cycles``); totals below cover the whole run
    _recent: list[CycleBatch] = field(default_factory=list, repr=False)
    n_cycles: int = 0
    peak_voltage_v: float = 0.0
    t_converge_s: float | None = None
    #: rig time the test started (heating included); t_start_s is motion start
    t_test_s: float = math.nan
    #: stabilising: settle time still to go, s (None otherwise)
    settle_left_s: float | None = None
    #: whole-run sums of the finite friction coefficients and film % of the cycles
    mu_sum: float = 0.0
    mu_n: int = 0
    film_sum: float = 0.0
    film_n: int = 0
    #: summary figures the worker adds at the end (bath, ambient, heating, simulated scar)
    figures: dict[str, float | None] = field(default_factory=dict)

    def add_cycles(self, rows: Sequence[CycleMetrics], tol: float = 0.01) -> None:
        """Keep the recent cycles and the whole-run statistics: count, peak voltage, and the
        start of the final stretch within +-tol of the target (the convergence time)."""
        batch = CycleBatch.from_rows(rows)
        n = len(batch)
        if n == 0:
            return
        c = batch.columns
        self.n_cycles += n
        for name, total, count in (
            ("friction_coefficient", "mu_sum", "mu_n"),
            ("film_pct", "film_sum", "film_n"),
        ):
            v = c[name][np.isfinite(c[name])]
            setattr(self, total, getattr(self, total) + float(v.sum()))
            setattr(self, count, getattr(self, count) + int(v.size))
        # fmax skips NaN as the per-row max() did
        self.peak_voltage_v = max(self.peak_voltage_v, float(np.fmax.reduce(c["peak_voltage_v"])))
        target = c["target_um"]
        with np.errstate(divide="ignore", invalid="ignore"):
            ok = (target > 0) & (np.abs(c["amplitude_um"] / target - 1.0) <= tol)
        bad = np.flatnonzero(~ok)
        if bad.size:  # the stretch starts after the last cycle out of band (None: it is last)
            self.t_converge_s = float(c["t_s"][bad[-1] + 1]) if bad[-1] + 1 < n else None
        elif self.t_converge_s is None:
            self.t_converge_s = float(c["t_s"][0])
        recent = self._recent
        recent.append(batch.tail(MAX_CYCLES_KEPT))
        if len(recent) > _BATCHES_KEPT:  # live blocks bring a cycle each: merge them
            recent[:] = [CycleBatch.concat(recent).tail(MAX_CYCLES_KEPT)]
        kept = sum(len(b) for b in recent)
        while kept - len(recent[0]) >= MAX_CYCLES_KEPT:
            kept -= len(recent.pop(0))

    @property
    def cycles(self) -> list[CycleMetrics]:
        """The most recent cycles (at least the last MAX_CYCLES_KEPT, when the run has them)."""
        return [m for b in self._recent for m in b]

    def summarise(self, last_s: float = 0.5) -> RunSummary:
        """Steady figures over the last ``last_s`` s and the whole-run statistics."""
        out = summarise(
            self.cycles,
            n_cycles=self.n_cycles,
            samples=self.samples,
            elapsed_s=self.elapsed_s,
            peak_voltage_v=self.peak_voltage_v,
            t_converge_s=self.t_converge_s,
            last_s=last_s,
        )
        means = {
            "friction_coefficient_mean": self.mu_sum / self.mu_n if self.mu_n else None,
            "film_pct_mean": self.film_sum / self.film_n if self.film_n else None,
        }
        return out.model_copy(update={**means, **self.figures})

    def time_left_s(self) -> float | None:
        """Test time still to go, s: unknown while heating, settle left + duration while
        stabilising, None once ended."""
        if self.state is RunState.HEATING or self.ended_at is not None:
            return None
        if self.state is RunState.STABILISING:
            return (self.settle_left_s or 0.0) + self.spec.duration_s
        return max(0.0, self.spec.duration_s - self.elapsed_s)

    def info(self) -> RunInfo:
        return RunInfo(
            run_id=self.run_id,
            spec=self.spec,
            state=self.state,
            started_at=self.started_at,
            ended_at=self.ended_at,
            elapsed_s=round(self.elapsed_s, 6),
            duration_s=self.spec.duration_s,
            reason=self.reason,
            summary=self.summary,
            by=self.by,
            time_left_s=self.time_left_s(),
        )
