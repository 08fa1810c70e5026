"""Geometry services every stage shares: edge tables and connectivity, the closest-point locator, the one projection onto T0, triangle intersections."""
