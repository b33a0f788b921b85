"""A scenario shown as TOML (every key spelled out, a comment per key) and in one line."""

from __future__ import annotations

import dataclasses

from orchestrator.scenario_sections import SECTIONS, Scenario
from orchestrator.toml_text import toml_value


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario with every key spelled out, as TOML with a comment per key."""
    lines = [
        f"name = {toml_value(scenario.name)}",
        f"description = {toml_value(scenario.description)}",
    ]
    for sec_name, cls in SECTIONS.items():
        section = getattr(scenario, sec_name)
        lines += ["", f"[{sec_name}]"]
        idle = _no_effect(sec_name, section)
        for f in dataclasses.fields(cls):
            value = getattr(section, f.name)
            text = f"{f.name} = {toml_value(value)}" if value not in (None, {}) else f"# {f.name} ="
            if f.name in idle:
                text = f"# {text}"
            doc = f.metadata["doc"]
            if (sec_name, f.name) == ("controller", "cutoff_order") and value is None:
                text, derived = _derived_cutoff(scenario)
                doc = f"{doc.split('; default')[0]}; {derived}"
            if f.metadata["choices"]:
                doc += ": " + " | ".join(f.metadata["choices"])
            lines.append(f"{text:<44} # {doc}")
    return "\n".join(lines) + "\n"


def _derived_cutoff(scenario: Scenario) -> tuple[str, str]:
    """The unset controller.cutoff_order as shown: commented out with the value the engine
    gives it (models.engine_settings.default_cutoff_order) and why."""
    from models.engine_settings import default_cutoff_order, default_cutoff_reason

    engine = scenario.engine.engine_data()
    return (
        f"# cutoff_order = {toml_value(default_cutoff_order(engine))}",
        f"unset, derived from {engine.name}: {default_cutoff_reason(engine)}",
    )


def _no_effect(sec_name: str, section) -> set[str]:
    """Keys shown commented out because they have no effect (and the loader refuses them
    beside the keys in effect): injectors.seed without injectors.spread."""
    if sec_name == "injectors" and section.spread is None:
        return {"seed"}
    return set()


def describe(scenario: Scenario) -> str:
    """One line: name and description."""
    return f"{scenario.name:<18} {scenario.description}"
