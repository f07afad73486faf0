"""Stiction scenarios and the thesis' compensator settings, loaded from ``scenarios.toml``.

Names: ``"<model>/<case>"`` for the rig scenarios of thesis Table 7.2 (``kano/undershoot``,
``he/overshoot``, ...) and ``"sim/<model>/<case>"`` for the Simulink study of Table 6.6
(``sim/choudhury/deadband``, ``sim/two_layer/no_offset``, ...).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

CASES = ("deadband", "undershoot", "no_offset", "overshoot")
RIG_MODELS = ("kano", "he")
THESIS_COMPENSATORS = ("knocker", "dither", "cr", "backlash_inverse", "lms_fir", "de_fir")
TABLE_COLUMNS = ("ISE%", "max_e%", "Var%", "E%", "SA")


@dataclass(frozen=True)
class Scenario:
    name: str
    model: str  # stiction model name in the block registry
    case: str
    params: dict[str, float]
    rig: bool  # True: Chapter 7 rig scenario; False: Chapter 6 simulation scenario


@cache
def _data() -> dict[str, Any]:
    text = resources.files(__package__).joinpath("scenarios.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def scenario_names() -> list[str]:
    d = _data()
    names = [f"{m}/{c}" for m, cases in d["rig"].items() for c in cases]
    names += [f"sim/{m}/{c}" for m, cases in d["sim"].items() for c in cases]
    return names


def get_scenario(name: str) -> Scenario:
    parts = name.split("/")
    d = _data()
    try:
        if len(parts) == 2:
            model, case = parts
            entry = d["rig"][model][case]
            rig = True
        elif len(parts) == 3 and parts[0] == "sim":
            _, model, case = parts
            entry = d["sim"][model][case]
            rig = False
        else:
            raise KeyError(name)
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}; accepted: {', '.join(scenario_names())}"
        ) from None
    return Scenario(name, model, case, dict(entry["params"]), rig)


def thesis_params(model: str, case: str) -> dict[str, dict[str, Any]]:
    """Chapter 7 compensator parameters (Tables 7.3-7.8) for a rig scenario."""
    return {k: dict(v) for k, v in _data()["thesis_params"][model][case].items()}


def thesis_table_7_9() -> dict[str, dict[str, dict[str, list[float]]]]:
    """``[compensator][model][case] -> [ISE%, max_e%, Var%, E%, SA]`` as printed in the thesis."""
    return _data()["thesis_table_7_9"]  # type: ignore[no-any-return]


def thesis_table_7_10() -> dict[str, list[int]]:
    """``[compensator] -> [variability rank, energy rank, stem-movement rank]`` (Kano model)."""
    return _data()["thesis_table_7_10"]  # type: ignore[no-any-return]


def tuning_ranges(compensator: str) -> dict[str, Any]:
    ranges = _data()["tuning_ranges"]
    if compensator not in ranges:
        raise ValueError(
            f"no DE tuning ranges for {compensator!r}; tunable: {', '.join(sorted(ranges))}"
        )
    return dict(ranges[compensator])
