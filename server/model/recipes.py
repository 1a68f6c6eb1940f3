"""The REST shape of a built-in recipe, as the start form's recipe picker needs it."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from server.recipes import Recipe, Tolerance


class ConditionSummary(BaseModel):
    """One condition; absent values are left out of the answer (so not required)."""

    label: str | None = None
    frequency_hz: float
    amplitude_um: float = Field(description="peak amplitude, µm (stroke p-p / 2)")
    normal_force_n: float
    duration_s: float
    fluid_temperature_c: float | None = Field(None, description="bath set point, °C")
    fluid_volume_ml: float | None = Field(None, description="test fluid volume, mL")
    tolerances: dict[str, Tolerance]
    spec: dict[str, Any] | None = Field(
        None,
        description="the TestSpec fields a start of this condition sets (bath and simulated"
        " fluid included), as the queue runs it; the form's picker applies them",
    )


class RecipeSummary(BaseModel):
    """Set points, bands, unconfirmed values and notes of a recipe."""

    name: str
    title: str
    standard: str
    edition: str
    settle_s: float
    conditions: list[ConditionSummary]
    unconfirmed: list[str]
    notes: str

    @classmethod
    def of(cls, recipe: Recipe) -> RecipeSummary:
        """The summary of ``recipe``: its fields of the same names."""
        return cls.model_validate(recipe, from_attributes=True)
