"""Run lifecycle: state machine, interlocks, per-cycle metrics and the control worker."""
