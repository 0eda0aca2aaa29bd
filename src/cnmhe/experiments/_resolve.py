"""Turn a method name and its files (--model, --bank) into a Method."""

from __future__ import annotations

from cnmhe.experiments._methods import Method, base_method, check_method


def resolve_method(name: str, model=None, bank=None) -> Method:
    check_method(name)
    if name == "base":
        if model is not None or bank is not None:
            raise ValueError("--method base uses no model; drop --model/--bank")
        return base_method()
    raise ValueError(f"method {name!r} is not available yet in this build; use --method base")
