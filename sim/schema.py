"""Scene schema layout: a registry of top-level scene-file sections.

Each domain keeps its schema module beside the code it configures (``sim/core/schema.py``,
``sim/springs/schema.py``, ``render/schema.py`` for the look and the output, ...). A module
declares pydantic models and registers them with :func:`register_section`; the loader in
``render.scene`` discovers every ``schema`` module, composes one scene model from the
registered sections, validates the TOML against it and calls each section's ``build`` in
``order``. Adding a section never means editing another domain's file.

Conventions for section models: subclass :class:`Section` (unknown keys are errors),
SI units, degrees only where users expect them (field of view, cone angles) and say so in
the field description.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field

# Shared field types of every domain's schema module.
Vec3 = tuple[float, float, float]
Color = Annotated[tuple[float, float, float], Field(description="linear RGB in [0, 1]")]
NAME_PATTERN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def check_name(v: str) -> str:
    """Prim-safe names: ASCII identifiers (they become USD prim names)."""
    if not NAME_PATTERN.match(v):
        raise ValueError("must be an ASCII identifier (letters, digits, _)")
    return v


Name = Annotated[str, AfterValidator(check_name)]


class Section(BaseModel):
    """Base of every scene-file table: unknown keys are errors, values are validated."""

    model_config = ConfigDict(extra="forbid", validate_default=True, allow_inf_nan=False)


@dataclass
class SectionSpec:
    key: str
    model: type[BaseModel]
    many: bool = False
    build: Callable[[Any, BuildContext], None] | None = None
    order: int = 100
    doc: str = ""
    required: bool = False


_SECTIONS: dict[str, SectionSpec] = {}


def register_section(
    key: str,
    model: type[BaseModel],
    *,
    many: bool = False,
    build: Callable[[Any, BuildContext], None] | None = None,
    order: int = 100,
    doc: str = "",
    required: bool = False,
) -> None:
    """Register a top-level scene section.

    Args:
        key: The TOML key (``[key]`` table, or ``[[key]]`` array of tables when ``many``).
        model: The pydantic model of one table.
        many: True for an array of tables (the value is a list of ``model``).
        build: ``build(value, ctx)`` adds to ``ctx.builder`` (value is the validated model,
            or the list of them when ``many``; ``None`` when the key is absent and not
            required). Runs in ascending ``order``: particles 0, forces 10, colliders 20,
            domains 50, render 90.
        order: Build order.
        doc: One line for the generated reference docs.
        required: The key must be present.
    """
    if key in _SECTIONS and _SECTIONS[key].model is not model:
        raise ValueError(f"scene section '{key}' registered twice")
    _SECTIONS[key] = SectionSpec(key, model, many, build, order, doc, required)


def sections() -> dict[str, SectionSpec]:
    return dict(_SECTIONS)


class BuildError(ValueError):
    """A semantic error found while building (a missing asset, an unknown material, ...).

    ``key`` is the key path in the scene file (``emitters[1].mesh``)."""

    def __init__(self, key: str, message: str, value: Any = None):
        super().__init__(message)
        self.key, self.value = key, value


@dataclass
class BuildContext:
    """What a section's ``build`` sees.

    Attributes:
        builder: The model builder every section adds to.
        scene: The whole validated scene (read other sections through it).
        scene_dir: Folder of the scene file; asset paths resolve against it.
        seed: The shot's random seed; ``rng`` is seeded from it (use it, never the global
            RNG, so the same seed gives the same bits).
        visuals: Engine objects that frontends draw (see ``render.adapters``).
        solver_options: Options for the solver factory, sections may add to them.
        materials: Names of the materials the look defines (for cross-checks).
        extras: Anything else a domain must hand to the frontend (scene graph, ...).
    """

    builder: Any
    scene: Any
    scene_dir: Path
    seed: int
    rng: np.random.Generator = None
    visuals: list[Any] = field(default_factory=list)
    solver_options: dict[str, Any] = field(default_factory=dict)
    materials: set[str] = field(default_factory=set)
    extras: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.rng is None:
            self.rng = np.random.default_rng(self.seed)

    def resolve_asset(self, key: str, path: str) -> Path:
        """Resolve an asset path relative to the scene file; error naming ``key`` if absent."""
        p = Path(path)
        if not p.is_absolute():
            p = self.scene_dir / p
        if not p.exists():
            raise BuildError(key, f"asset file '{path}' not found (looked at {p.resolve()})", path)
        return p

    def check_material(self, key: str, name: str | None) -> None:
        if name is not None and self.materials and name not in self.materials:
            known = ", ".join(sorted(self.materials))
            raise BuildError(key, f"unknown material '{name}' (defined: {known})", name)
