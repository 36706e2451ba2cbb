"""Geometry: skeletons, closest-point projections, boundary ray queries."""
