"""Values of FMI 2.0 variables: which may be set, and the checked value to set.

A value given by a user (a parameter or start value of a component, a value set during a
run) is checked against the variable as its modelDescription.xml declares it and turned
into the plain Python value the FMI call takes:

- Real: any real number (``float``, ``int``, numpy floating and integer scalars) -> float;
- Integer: an integral number within int32 (``fmi2Integer`` is a C int) -> int;
- Boolean: ``bool`` or ``numpy.bool_`` -> bool (not 0/1: a typo would pass silently);
- Enumeration: an item name (str) or an item value (integral) -> the item's int value;
- String: ``str``.

and it must lie within the declared ``min``/``max`` (Real, Integer, Enumeration).
"""

from __future__ import annotations

import numbers

import numpy as np

from orchestrator.cosim.errors import InputError

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1

#: Which variables may be set before initialisation (FMI 2.0, section 3.2.3 and the
#: causality/variability/initial table): inputs, and every non-constant variable whose
#: ``initial`` is exact or approx (parameters, start values of states and locals).
SETTABLE_INITIAL = ("exact", "approx")


def settable_before_initialization(var) -> bool:
    """True if FMI 2.0 lets a master set ``var`` after fmi2Instantiate (its start value)."""
    return var.causality == "input" or (
        var.variability != "constant" and var.initial in SETTABLE_INITIAL
    )


def settable_while_stepping(var) -> bool:
    """True if FMI 2.0 lets a master set ``var`` between communication steps: inputs and
    tunable parameters."""
    return var.causality == "input" or (
        var.causality == "parameter" and var.variability == "tunable"
    )


def value_during_run(system, component: str, var, value):
    """The checked ``value`` for ``component``'s variable ``var`` set between steps.

    Raises InputError unless ``var`` is an input or tunable parameter not driven by a
    connection and ``value`` fits it.
    """
    where = f"{component}.{var.name}"
    if not settable_while_stepping(var):
        raise InputError(
            f"{where} has causality {var.causality!r}, variability {var.variability!r}; "
            "between steps only inputs and tunable parameters can be set"
        )
    if any(con.end == (component, var.name) for con in system.connections):
        raise InputError(f"{where} is driven by a connection")
    value, why = checked_value(var, value)
    if why is not None:
        raise InputError(f"{where} {why}")
    return value


def _plain(value):
    """A numpy scalar as the Python scalar it holds (np.bool_ -> bool, np.int64 -> int...)."""
    return value.item() if isinstance(value, np.generic) else value


def checked_value(var, value) -> tuple[object, str | None]:
    """``(value to set, None)`` or ``(None, why it is refused)`` for variable ``var``.

    The reason names the value, its type and what the variable allows.
    """
    value = _plain(value)
    kind = var.type
    if kind == "Boolean":
        if isinstance(value, bool):
            return value, None
        return None, f"= {value!r} is {type(value).__name__}; the variable is Boolean (True/False)"
    if kind == "String":
        if isinstance(value, str):
            return value, None
        return None, f"= {value!r} is {type(value).__name__}; the variable is String"
    if kind == "Enumeration":
        items = dict(var.items)
        if isinstance(value, str):
            if value not in items:
                return None, (
                    f"= {value!r} is not an item of enumeration {var.declared_type!r}; "
                    f"items: {', '.join(f'{n} ({v})' for n, v in var.items)}"
                )
            value = items[value]
        elif isinstance(value, numbers.Integral) and not isinstance(value, bool):
            if int(value) not in items.values():
                return None, (
                    f"= {value!r} is no item value of enumeration {var.declared_type!r}; "
                    f"items: {', '.join(f'{n} ({v})' for n, v in var.items)}"
                )
            value = int(value)
        else:
            return None, (
                f"= {value!r} is {type(value).__name__}; the variable is an Enumeration "
                f"({var.declared_type}): give an item name or its integer value"
            )
    elif kind == "Integer":
        if not isinstance(value, numbers.Integral) or isinstance(value, bool):
            return None, f"= {value!r} is {type(value).__name__}; the variable is Integer"
        value = int(value)
        if not INT32_MIN <= value <= INT32_MAX:
            return None, (
                f"= {value} is outside the range of an FMI 2.0 Integer (int32: "
                f"{INT32_MIN} .. {INT32_MAX})"
            )
    elif kind == "Real":
        if not isinstance(value, numbers.Real) or isinstance(value, bool):
            return None, f"= {value!r} is {type(value).__name__}; the variable is Real"
        value = float(value)
    low, high = var.min, var.max
    if (low is not None and value < low) or (high is not None and value > high):
        return None, (
            f"= {value!r} is outside the declared range "
            f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
        )
    return value, None


def item_name(var, value: int) -> str:
    """The name of the item of Enumeration ``var`` with value ``value``."""
    return next(name for name, v in var.items if v == value)
