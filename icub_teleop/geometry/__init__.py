"""Geometry helpers every layer uses: rotations (quaternions w, x, y, z;
rotation matrices; rotation vectors; Drake's roll-pitch-yaw) and convex
support polygons on the ground plane (half-spaces A p <= b, signed
distances, shrinking by a margin). Plain numpy; no Drake systems.
"""

from . import polygon, rotations
from .polygon import HeldHull, SupportPolygon

__all__ = ["HeldHull", "SupportPolygon", "polygon", "rotations"]
