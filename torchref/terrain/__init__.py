"""Terrain: one heightfield geometry, curriculum generator, foothold polygons and their index.

Import sub-modules explicitly, e.g. ``from torchref.terrain.heightfield import HeightField``.
"""
