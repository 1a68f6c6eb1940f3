// The recipe picker: built-in recipes (GET /api/recipes) and the paper's presets
// (GET /api/presets) fill the form's set points; the recipe's notes and its unconfirmed
// values are shown next to it (they are editable defaults, never hard-wired limits).
// Each test is offered once: a preset whose set points a recipe condition already has (the
// Table III grid is also the "paper-table-iii" recipe) is left out, the recipe kept.

import { api } from "./api.js";
import { el, labelOf, unitOf, valuesText, withUnit, words } from "./format.js";

const SET_POINTS = ["frequency_hz", "amplitude_um", "normal_force_n", "duration_s"];

/** "conditions[*].tolerances.amplitude_um" -> "amplitude tolerance". */
function plainPaths(paths) {
  const words = paths.map((p) => {
    const parts = p.replace(/\[\*\]|\[\d+\]/g, "").split(".");
    const last = labelOf(parts[parts.length - 1]).toLowerCase();
    return parts.includes("tolerances") ? `${last} tolerance` : last;
  });
  return [...new Set(words)].join(", ");
}

/** "50|200|6" for a spec's frequency, amplitude and normal force (what makes a test the same). */
function setPointKey(spec) {
  return ["frequency_hz", "amplitude_um", "normal_force_n"].map((k) => Number(spec[k])).join("|");
}

export class RecipePicker {
  constructor(select, info, form) {
    this.select = select;
    this.info = info;
    this.form = form;
    this.choices = new Map(); // option value -> {spec, recipe?, condition?}
    this.current = null; // the choice applied last
    this.onChoice = null; // onChoice(choice | null) after a choice is applied
    select.addEventListener("change", () => this.apply(select.value));
  }

  async load() {
    const [recipes, presets] = await Promise.all([api.recipes(), api.presets()]);
    this.select.replaceChildren(el("option", { value: "", text: "— custom —" }));
    this.choices.clear();
    if (recipes.ok && Array.isArray(recipes.data)) {
      for (const r of recipes.data) {
        const group = el("optgroup", { label: `${r.title}` });
        (r.conditions || []).forEach((c, i) => {
          const key = `recipe:${r.name}:${i}`;
          // the server's spec for the condition (bath and fluid too), else the set points
          const spec = c.spec ? { ...c.spec } : Object.fromEntries(SET_POINTS.filter((k) => c[k] !== undefined).map((k) => [k, c[k]]));
          spec.recipe = r.name;
          spec.recipe_condition = i; // ignored by a form whose schema has no such field
          const option = el("option", { value: key, text: c.label || `${r.name} #${i + 1}` });
          this.choices.set(key, { spec, recipe: r, condition: c, option });
          group.append(option);
        });
        this.select.append(group);
      }
    }
    const offered = new Map([...this.choices.values()].map((c) => [setPointKey(c.spec), c]));
    if (presets.ok && Array.isArray(presets.data)) {
      for (const p of presets.data) {
        const same = offered.get(setPointKey(p.spec || {}));
        const name = String(p.title || p.name).split(":")[0];
        // the recipe's option says what else the test is known as (e.g. the Table IV tuning point)
        if (same && !same.recipe.title.includes(name)) same.option.textContent += ` · ${name}`;
      }
      const fresh = presets.data.filter((p) => !offered.has(setPointKey(p.spec || {})));
      const group = el("optgroup", { label: fresh.length === 1 ? "Paper preset" : "Paper presets" });
      for (const p of fresh) {
        const key = `preset:${p.name}`;
        this.choices.set(key, { spec: { ...p.spec, recipe: null, recipe_condition: null }, preset: p });
        group.append(el("option", { value: key, text: p.title || p.name }));
      }
      if (fresh.length) this.select.append(group);
    }
    if (!recipes.ok && !presets.ok) this.info.textContent = `recipes unavailable (${recipes.message})`;
  }

  apply(key) {
    const choice = this.choices.get(key) || null;
    this.current = choice;
    if (this.onChoice) this.onChoice(choice);
    this.info.replaceChildren();
    this.info.hidden = !choice;
    if (!choice) {
      this.form.setValue("recipe", null);
      this.form.setValue("recipe_condition", null);
      if (this.form.markBaseline) this.form.markBaseline(false);
      return;
    }
    for (const [path, value] of Object.entries(choice.spec)) this.form.setValue(path, value);
    if (this.form.markBaseline) this.form.markBaseline(Boolean(choice.recipe));
    if (choice.recipe) {
      const r = choice.recipe;
      const c = choice.condition;
      const bands = Object.entries(c.tolerances || {})
        .map(([k, t]) => `${words(k)} ${t.plus_minus !== undefined ? `± ${withUnit(t.plus_minus, unitOf(k))}` : valuesText(t)}`)
        .join("; ");
      // the method's spec sets the bath (the rig heats it); the fluid volume is the operator's
      const bath = choice.spec.fluid_temperature_c ?? null;
      const fill = c.fluid_volume_ml ?? null;
      const extras = [
        bath !== null ? `the rig heats the bath to ${withUnit(bath, "°C")}` : null,
        c.fluid_temperature_c != null && bath === null ? `bath ${withUnit(c.fluid_temperature_c, "°C")} (not set by the rig)` : null,
        fill !== null ? `fill ${withUnit(fill, "mL")} of the sample (checklist)` : null,
      ].filter(Boolean).join("; ");
      this.info.append(
        el("div", {}, el("b", { text: r.standard }), ` (edition: ${r.edition || "unspecified"})`),
        extras ? el("div", { class: "muted", text: extras }) : null,
        bands ? el("div", { class: "muted", text: `tolerances: ${bands}` }) : null,
        r.unconfirmed && r.unconfirmed.length
          ? el("div", { class: "unconfirmed", text: `Not yet confirmed against the standard's text: ${plainPaths(r.unconfirmed)}.` })
          : null,
        r.notes ? el("details", {}, el("summary", { text: "notes" }), el("p", { text: r.notes })) : null,
      );
    } else if (choice.preset) {
      this.info.append(el("div", { class: "muted", text: choice.preset.title }));
    }
  }
}
