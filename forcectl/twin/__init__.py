"""Digital twin: anatomy, signed distance fields, drilling and registration."""

from __future__ import annotations

from .anatomy import Anatomy

__all__ = ["Anatomy"]
