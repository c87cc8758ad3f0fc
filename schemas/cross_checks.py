"""A record's cross-field rules, checked once: when the record is built.

pydantic reruns a ``mode="after"`` model validator whenever a built instance is handed to
another model's field (``revalidate_instances="never"`` notwithstanding; pydantic issue
12085), so a view's label rows were checked again inside its view record, and an object's
tables again inside its annotation. Records are frozen and their arrays read-only, so an
instance that was built has passed its rules and still does.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from pydantic import BaseModel, ModelWrapValidatorHandler, model_validator

M = TypeVar("M", bound=BaseModel)


def cross_check(rules: Callable[[M], M]) -> Any:
    """``rules`` (the built model in, the model out, or ``ValueError``) as the model's
    validator, run when the model is built from data and skipped for an instance of it."""

    def once(cls: type[M], data: Any, handler: ModelWrapValidatorHandler[M]) -> M:
        if isinstance(data, cls):
            return data
        return rules(handler(data))

    once.__name__, once.__doc__ = rules.__name__, rules.__doc__
    return model_validator(mode="wrap")(once)  # type: ignore[arg-type]
