"""Named method components and the registries that hold them (one registry per kind).

A component is a small frozen dataclass (a source term, a Laplacian, a linear solver...)
with a registered ``name``, a one-line ``description`` and a ``citation``. Its
parameters are dataclass fields; a parameter that users set in the case file is
declared with :func:`option`, which names its configuration key, unit, default and
allowed range. The configuration (:mod:`mpsflow.config`) validates those keys,
``mpsflow cases`` lists the components, and the step builds each chosen component
once with :meth:`Component.from_settings`.

Adding a component is one decorated class::

    @SOURCE_TERMS.register
    @dataclass(frozen=True)
    class MySource(SourceTerm):
        name = "mine"
        description = "..."
        citation = "Author (year), doi:..."
        gain: float = option("my_gain", 1.0, "gain of my source", "-", gt=0)

This module imports nothing else of mpsflow: every layer may use it.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Self, TypeVar

#: Units of a length option given in multiples of the particle spacing or of h.
SPACING_UNIT: str = "l0"
SMOOTHING_UNIT: str = "h"


@dataclass(frozen=True)
class Option:
    """A configuration key that a component adds to its section of the case file.

    ``annotation`` is the value's type (``float``, ``int``, ``bool``) or a
    ``typing.Literal`` of the allowed strings; ``constraints`` are pydantic's numeric
    bounds (``gt``, ``ge``, ``lt``, ``le``); a length in units of l0 or h is scaled to
    metres by :meth:`Component.from_settings`. ``superseded_by`` names another option
    of the same section that, while it is > 0, makes this one ineffective (the
    configuration refuses this one then, unless it is at its default).
    """

    key: str
    default: Any
    description: str
    unit: str
    annotation: Any = float
    constraints: tuple[tuple[str, float], ...] = ()
    superseded_by: str = ""


def option(key: str, default: Any, description: str, unit: str, annotation: Any = float,
           superseded_by: str = "", **constraints: float) -> Any:
    """A dataclass field of a component that users set as ``<section>.<key>``."""
    return dataclasses.field(default=default, metadata={
        "option": Option(key, default, description, unit, annotation,
                         tuple(sorted(constraints.items())), superseded_by)})


class Component:
    """Base of every method component: a frozen dataclass with a name and a citation."""

    name: ClassVar[str]
    description: ClassVar[str]
    citation: ClassVar[str]

    @classmethod
    def options(cls) -> tuple[tuple[str, Option], ...]:
        """(field name, option) of every configurable parameter, in field order."""
        if not dataclasses.is_dataclass(cls):
            return ()
        return tuple((f.name, f.metadata["option"]) for f in dataclasses.fields(cls)
                     if "option" in f.metadata)

    @classmethod
    def from_settings(cls, settings: Mapping[str, Any], l0: float, h: float) -> Self:
        """The component with its options read from ``settings`` (a section of the
        configuration, keys as declared), lengths scaled from units of l0 or h to metres."""
        scale = {SPACING_UNIT: l0, SMOOTHING_UNIT: h}
        values = {}
        for field_name, opt in cls.options():
            value = settings[opt.key]
            values[field_name] = value * scale[opt.unit] if opt.unit in scale else value
        return cls(**values)

    def parameters(self) -> dict[str, Any]:
        """The component's parameter values (SI units), for logs and summaries."""
        if not dataclasses.is_dataclass(self):
            return {}
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


C = TypeVar("C", bound=Component)


class UnknownComponentError(ValueError):
    """A name that no component of a registry has; ``str(err)`` is one line."""


class Registry(Generic[C]):
    """The components of one kind, by name, in registration order.

    ``key`` is the configuration key that selects one (e.g. ``numerics.source``); it
    names the field in error messages.
    """

    def __init__(self, kind: str, key: str) -> None:
        self.kind = kind
        self.key = key
        self._classes: dict[str, type[C]] = {}

    def register(self, cls: type[C]) -> type[C]:
        """Class decorator: add ``cls`` under ``cls.name`` (a name is registered once)."""
        name = getattr(cls, "name", None)
        if not isinstance(name, str) or not name:
            raise TypeError(f"{cls.__name__}: a registered {self.kind} needs a class "
                            "attribute 'name'")
        if name in self._classes:
            raise ValueError(f"{self.kind} {name!r} registered twice")
        for attribute in ("description", "citation"):
            if not isinstance(getattr(cls, attribute, None), str):
                raise TypeError(f"{cls.__name__}: a registered {self.kind} needs a class "
                                f"attribute {attribute!r}")
        self._classes[name] = cls
        return cls

    def remove(self, name: str) -> None:
        """Withdraw the component ``name`` (a plugin replacing it registers its own)."""
        del self._classes[name]

    def names(self) -> tuple[str, ...]:
        """Registered names, in registration order."""
        return tuple(self._classes)

    def __contains__(self, name: object) -> bool:
        return name in self._classes

    def __iter__(self) -> Iterator[str]:
        return iter(self._classes)

    def __len__(self) -> int:
        return len(self._classes)

    def items(self) -> Iterator[tuple[str, type[C]]]:
        """(name, class) pairs in registration order."""
        return iter(self._classes.items())

    def unknown(self, name: object) -> str:
        """The one-line message for a name that is not registered, with the closest one."""
        close = (difflib.get_close_matches(name, list(self._classes), n=1)
                 if isinstance(name, str) else [])
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return (f"{self.key} = {name!r}: unknown {self.kind}{hint}; allowed: "
                f"{', '.join(self._classes)}")

    def __getitem__(self, name: str) -> type[C]:
        try:
            return self._classes[name]
        except KeyError:
            raise UnknownComponentError(self.unknown(name)) from None

    def validate(self, name: object) -> str:
        """``name`` if registered, else raise :class:`UnknownComponentError`."""
        if name not in self._classes:
            raise UnknownComponentError(self.unknown(name))
        return str(name)

    def options(self) -> dict[str, tuple[Option, tuple[str, ...]]]:
        """Every option the registered components declare, by key, with the names of
        the components that read it (components may share a key; they must agree on it)."""
        found: dict[str, tuple[Option, tuple[str, ...]]] = {}
        for name, cls in self._classes.items():
            for _, opt in cls.options():
                if opt.key in found:
                    known, users = found[opt.key]
                    if known != opt:
                        raise ValueError(f"{self.kind} {name!r}: option {opt.key!r} differs "
                                         f"from the one of {', '.join(users)}")
                    found[opt.key] = (known, (*users, name))
                else:
                    found[opt.key] = (opt, (name,))
        return found
