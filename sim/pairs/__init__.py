"""Kinema engine: pairs (see the issue that owns it). Public names are listed in __all__."""

__all__: list[str] = []
